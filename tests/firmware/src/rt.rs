//! A freestanding x86-64 Linux runtime: entry point, `exit_group`, `write`, and the mem functions
//! the compiler may call (there is no libc). Nothing here can panic.

use core::arch::{asm, naked_asm};

/// The process entry point: align the stack and call the program.
#[unsafe(naked)]
#[unsafe(no_mangle)]
pub unsafe extern "C" fn _start() -> ! {
    naked_asm!("xor ebp, ebp", "and rsp, -16", "call {entry}", "ud2", entry = sym entry)
}

extern "C" fn entry() -> ! {
    exit(crate::app::main())
}

/// `exit_group(code)`.
pub fn exit(code: i32) -> ! {
    // SAFETY: the exit_group syscall takes one integer argument and does not return.
    unsafe { asm!("syscall", in("rax") 231usize, in("rdi") code as isize, options(noreturn, nostack)) }
}

/// `write(1, buf)`, standard output (best effort: the result is ignored).
pub fn write(buf: &[u8]) {
    write_fd(1, buf)
}

/// `write(2, buf)`, standard error (best effort).
pub fn write_err(buf: &[u8]) {
    write_fd(2, buf)
}

fn write_fd(fd: usize, buf: &[u8]) {
    // SAFETY: write(2) reads `len` bytes from `ptr`, which `buf` owns; rcx and r11 are clobbered
    // by `syscall`.
    unsafe {
        asm!(
            "syscall",
            inlateout("rax") 1usize => _,
            in("rdi") fd,
            in("rsi") buf.as_ptr(),
            in("rdx") buf.len(),
            lateout("rcx") _,
            lateout("r11") _,
            options(nostack),
        )
    }
}

/// # Safety
/// C `memcpy`: `d` and `s` valid for `n` bytes, not overlapping.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn memcpy(d: *mut u8, s: *const u8, n: usize) -> *mut u8 {
    // SAFETY: the caller's contract; `rep movsb` copies rcx bytes forward (DF is clear per ABI).
    unsafe {
        asm!("rep movsb", inout("rcx") n => _, inout("rdi") d => _, inout("rsi") s => _, options(nostack, preserves_flags))
    };
    d
}

/// # Safety
/// C `memmove`: `d` and `s` valid for `n` bytes, may overlap.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn memmove(d: *mut u8, s: *const u8, n: usize) -> *mut u8 {
    if (d as usize) <= (s as usize) || (d as usize) >= (s as usize).wrapping_add(n) {
        // SAFETY: forward copy is correct when the destination starts before the source.
        unsafe {
            asm!("rep movsb", inout("rcx") n => _, inout("rdi") d => _, inout("rsi") s => _, options(nostack, preserves_flags))
        };
    } else if n > 0 {
        // SAFETY: backward copy (DF set, restored) from the last byte when the destination
        // overlaps the source's tail.
        unsafe {
            asm!(
                "std", "rep movsb", "cld",
                inout("rcx") n => _,
                inout("rdi") d.add(n - 1) => _,
                inout("rsi") s.add(n - 1) => _,
                options(nostack),
            )
        };
    }
    d
}

/// # Safety
/// C `memset`: `d` valid for `n` bytes.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn memset(d: *mut u8, c: i32, n: usize) -> *mut u8 {
    // SAFETY: the caller's contract; `rep stosb` stores al rcx times forward.
    unsafe {
        asm!("rep stosb", inout("rcx") n => _, inout("rdi") d => _, in("al") c as u8, options(nostack, preserves_flags))
    };
    d
}

/// # Safety
/// C `memcmp`: `a` and `b` valid for `n` bytes.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn memcmp(a: *const u8, b: *const u8, n: usize) -> i32 {
    let mut i = 0;
    while i < n {
        // SAFETY: i < n; volatile so the loop is not turned back into a memcmp call.
        let (x, y) = unsafe { (a.add(i).read_volatile(), b.add(i).read_volatile()) };
        if x != y {
            return x as i32 - y as i32;
        }
        i += 1;
    }
    0
}

/// # Safety
/// C `bcmp`: as `memcmp`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn bcmp(a: *const u8, b: *const u8, n: usize) -> i32 {
    // SAFETY: same contract.
    unsafe { memcmp(a, b, n) }
}
