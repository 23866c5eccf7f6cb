//! Artifact 1, no std / no alloc: a `#![no_std]` executable with its own panic handler and no
//! global allocator that loads a bundle and runs the tick. std anywhere in the dependency graph
//! fails this build with E0152 (duplicate `panic_impl`); an allocation fails it with "no global
//! memory allocator found".
#![no_std]
#![no_main]

#[path = "../app.rs"]
mod app;
#[path = "../rt.rs"]
mod rt;

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    rt::exit(101)
}
