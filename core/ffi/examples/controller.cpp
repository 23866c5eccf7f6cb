// A 1 kHz control loop that runs the Foresight monitor through the C ABI (include/foresight.h),
// the way a libfranka controller would: each callback begins a monitor tick when the last one has
// finished and advances it by a fixed budget of work units, so the monitor's cost per callback
// stays bounded and its verdict rate is what that budget allows.
//
//   controller BUNDLE [--seconds S] [--budget UNITS] [--period-us P] [--kernels PATH] [--no-sleep] [--check]
//
// Prints the kernel path, the per-call cost of the monitor (median, p99, worst), the verdict rate
// and how often it asked for help. --kernels runs the monitor on PATH (a name of fs_kernels_name:
// scalar, avx2, avx-vnni-256, avx512-vnni, amx; default detect, the fastest without AMX) and exits
// with status 3 if this CPU cannot run it. --check also runs a second monitor, on the detected
// path, with fs_monitor_step on the same inputs (outside the timed part) and exits non-zero unless
// every verdict is identical. The inputs are
// smooth signals inside the bundle's trusted ranges (read through fs_monitor_input_range).
//
// Build: g++ -std=c++17 -O2 -I core/ffi/include controller.cpp libforesight_ffi.a -lpthread -ldl -lm

#include "foresight.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <memory>
#include <string>
#include <thread>
#include <time.h>
#include <vector>

namespace {

struct FreeDeleter {
  void operator()(void *p) const { std::free(p); }
};
using AlignedBuffer = std::unique_ptr<uint8_t, FreeDeleter>;

// `len` bytes at a 16-aligned address (aligned_alloc needs a multiple of the alignment).
AlignedBuffer aligned_buffer(size_t len) {
  size_t rounded = (len + 15) / 16 * 16;
  return AlignedBuffer(static_cast<uint8_t *>(std::aligned_alloc(16, rounded == 0 ? 16 : rounded)));
}

bool check(FsStatus s, const char *what) {
  if (s != FS_STATUS_OK) {
    std::fprintf(stderr, "error: %s: %s\n", what, fs_status_name(static_cast<int32_t>(s)));
    return false;
  }
  return true;
}

// This thread's CPU time in ns: the monitor's own cost, without the time the OS gave to other
// processes in between (the wall-clock figures include that).
double thread_cpu_ns() {
  timespec ts;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) * 1e9 + static_cast<double>(ts.tv_nsec);
}

bool same_verdict(const FsVerdict &a, const FsVerdict &b) {
  return a.ask_for_help == b.ask_for_help && a.ood == b.ood && a.failure_tick == b.failure_tick &&
         a.reason == b.reason && a.untrusted == b.untrusted && a.untrusted_index == b.untrusted_index &&
         std::memcmp(&a.ood_score, &b.ood_score, sizeof(float)) == 0 &&
         std::memcmp(&a.failure_score, &b.failure_score, sizeof(float)) == 0 &&
         a.failure_votes == b.failure_votes && a.gate_count == b.gate_count && a.ood_terms == b.ood_terms &&
         a.ood_tick_sum == b.ood_tick_sum && a.ood_sum == b.ood_sum && a.tick == b.tick;
}

// One input signal per component: a sinusoid around the middle of its trusted range.
struct Signal {
  float centre, amplitude, freq, phase;
};

}  // namespace

int main(int argc, char **argv) {
  if (argc < 2) {
    std::fprintf(stderr,
                 "usage: %s BUNDLE [--seconds S] [--budget UNITS] [--period-us P] [--kernels PATH] [--no-sleep] "
                 "[--check]\n",
                 argv[0]);
    return 2;
  }
  double seconds = 2.0;
  long budget = 32;
  long period_us = 1000;
  bool sleep = true, check_step = false;
  std::string kernels_name = "detect";
  for (int i = 2; i < argc; ++i) {
    std::string a = argv[i];
    if (a == "--seconds" && i + 1 < argc) {
      seconds = std::atof(argv[++i]);
    } else if (a == "--budget" && i + 1 < argc) {
      budget = std::atol(argv[++i]);
    } else if (a == "--period-us" && i + 1 < argc) {
      period_us = std::atol(argv[++i]);
    } else if (a == "--kernels" && i + 1 < argc) {
      kernels_name = argv[++i];
    } else if (a == "--no-sleep") {
      sleep = false;
    } else if (a == "--check") {
      check_step = true;
    } else {
      std::fprintf(stderr, "error: unknown argument %s\n", a.c_str());
      return 2;
    }
  }
  if (budget < 1 || period_us < 1 || !(seconds > 0.0)) {
    std::fprintf(stderr, "error: --budget, --period-us and --seconds must be positive\n");
    return 2;
  }
  if (fs_abi_version() != FS_ABI_VERSION) {
    std::fprintf(stderr, "error: library ABI %u, header %u\n", fs_abi_version(), FS_ABI_VERSION);
    return 1;
  }

  // The bundle, read into 16-aligned memory (the monitor reads it in place).
  std::ifstream file(argv[1], std::ios::binary | std::ios::ate);
  if (!file) {
    std::fprintf(stderr, "error: cannot open %s\n", argv[1]);
    return 1;
  }
  size_t bundle_len = static_cast<size_t>(file.tellg());
  AlignedBuffer bundle = aligned_buffer(bundle_len);
  file.seekg(0);
  file.read(reinterpret_cast<char *>(bundle.get()), static_cast<std::streamsize>(bundle_len));
  if (!file) {
    std::fprintf(stderr, "error: cannot read %s\n", argv[1]);
    return 1;
  }

  size_t mem_len = 0;
  if (!check(fs_monitor_memory_bytes(bundle.get(), bundle_len, &mem_len), "fs_monitor_memory_bytes")) return 1;
  AlignedBuffer mem = aligned_buffer(mem_len);
  AlignedBuffer mem_ref = aligned_buffer(check_step ? mem_len : 16);
  FsMonitor *monitor = nullptr, *reference = nullptr;
  if (!check(fs_monitor_init(bundle.get(), bundle_len, mem.get(), mem_len, &monitor), "fs_monitor_init")) return 1;
  if (check_step &&
      !check(fs_monitor_init(bundle.get(), bundle_len, mem_ref.get(), mem_len, &reference), "fs_monitor_init")) {
    return 1;
  }
  // The kernel path by name: the FS_KERNELS_* value whose fs_kernels_name it is.
  uint32_t kernels = FS_KERNELS_DETECT;
  while (kernels <= FS_KERNELS_AMX && kernels_name != fs_kernels_name(kernels)) ++kernels;
  if (kernels > FS_KERNELS_AMX) {
    std::fprintf(stderr, "error: unknown kernel path %s\n", kernels_name.c_str());
    return 2;
  }
  FsStatus set = fs_monitor_set_kernels(monitor, kernels);
  if (set == FS_STATUS_KERNELS_UNAVAILABLE) {
    std::fprintf(stderr, "error: fs_monitor_set_kernels(%s): %s\n", kernels_name.c_str(),
                 fs_status_name(static_cast<int32_t>(set)));
    return 3;
  }
  if (!check(set, "fs_monitor_set_kernels") || !check(fs_monitor_kernels(monitor, &kernels), "fs_monitor_kernels")) {
    return 1;
  }
  FsDims dims;
  if (!check(fs_monitor_dims(monitor, &dims), "fs_monitor_dims")) return 1;

  std::vector<Signal> obs_sig(dims.observation_width), act_sig(dims.action_width);
  for (uint32_t which = 0; which < 2; ++which) {
    std::vector<Signal> &sig = which == FS_INPUT_OBSERVATION ? obs_sig : act_sig;
    for (uint32_t i = 0; i < sig.size(); ++i) {
      float lo = 0, hi = 0;
      if (!check(fs_monitor_input_range(monitor, which, i, &lo, &hi), "fs_monitor_input_range")) return 1;
      float k = static_cast<float>(i + 1 + 31 * which);
      sig[i] = {0.5f * (lo + hi), 0.3f * (hi - lo), 0.2f + 0.05f * std::fmod(k * 7.0f, 11.0f), k};
    }
  }
  std::vector<float> obs(dims.observation_width), act(dims.action_width);
  std::vector<float> tick_obs, tick_act;  // the inputs the tick in progress began with

  const long calls = std::max(1L, static_cast<long>(seconds * 1e6 / static_cast<double>(period_us)));
  std::vector<double> cost_us(static_cast<size_t>(calls)), cpu_us(static_cast<size_t>(calls));
  long verdicts = 0, asks = 0, warming = 0, mismatches = 0, late = 0;
  bool in_tick = false;
  using clock = std::chrono::steady_clock;
  const auto period = std::chrono::microseconds(period_us);
  const auto begin_time = clock::now();
  auto next = begin_time;
  for (long c = 0; c < calls; ++c) {
    // The control law would run here; this cycle's robot state is the monitor's input.
    float t = static_cast<float>(c) * static_cast<float>(period_us) * 1e-6f;
    for (size_t i = 0; i < obs.size(); ++i) {
      obs[i] = obs_sig[i].centre + obs_sig[i].amplitude * std::sin(obs_sig[i].freq * t + obs_sig[i].phase);
    }
    for (size_t i = 0; i < act.size(); ++i) {
      act[i] = act_sig[i].centre + act_sig[i].amplitude * std::sin(act_sig[i].freq * t + act_sig[i].phase);
    }

    // The monitor's share of the callback: begin a tick if none is running, then one slice.
    FsVerdict v;
    auto start = clock::now();
    const double cpu_start = thread_cpu_ns();
    FsStatus began = FS_STATUS_OK;
    const bool began_now = !in_tick;
    if (!in_tick) {
      began = fs_monitor_begin(monitor, obs.data(), obs.size(), act.data(), act.size());
      in_tick = true;
    }
    FsStatus s = fs_monitor_advance(monitor, static_cast<uint32_t>(budget), &v);
    const double cpu_stop = thread_cpu_ns();
    auto stop = clock::now();
    cost_us[static_cast<size_t>(c)] = std::chrono::duration<double, std::micro>(stop - start).count();
    cpu_us[static_cast<size_t>(c)] = (cpu_stop - cpu_start) * 1e-3;

    if (!check(began, "fs_monitor_begin")) return 1;
    if (began_now) {
      tick_obs = obs;  // the reference monitor's step gets the inputs this tick began with
      tick_act = act;
    }
    if (s == FS_STATUS_OK) {
      in_tick = false;
      ++verdicts;
      asks += v.ask_for_help ? 1 : 0;
      warming += v.reason == FS_REASON_WARMING_UP ? 1 : 0;
      if (check_step) {
        // The same tick in one call on the reference monitor (outside the timed part).
        FsVerdict r;
        if (!check(fs_monitor_step(reference, tick_obs.data(), tick_obs.size(), tick_act.data(), tick_act.size(), &r),
                   "fs_monitor_step")) {
          return 1;
        }
        mismatches += same_verdict(v, r) ? 0 : 1;
      }
    } else if (s != FS_STATUS_PENDING) {
      check(s, "fs_monitor_advance");
      return 1;
    }
    if (sleep) {
      next += period;
      if (clock::now() > next) ++late;
      std::this_thread::sleep_until(next);
    }
  }
  const double elapsed = std::chrono::duration<double>(clock::now() - begin_time).count();

  std::vector<double> sorted = cost_us, sorted_cpu = cpu_us;
  std::sort(sorted.begin(), sorted.end());
  std::sort(sorted_cpu.begin(), sorted_cpu.end());
  auto at = [](const std::vector<double> &v, double q) { return v[static_cast<size_t>(q * static_cast<double>(v.size() - 1))]; };
  auto pct = [&](double q) { return at(sorted, q); };
  const long skip = std::min(calls - 1, 100L);
  const double worst_warm = *std::max_element(cost_us.begin() + skip, cost_us.end());
  const double loop_seconds = static_cast<double>(calls) * static_cast<double>(period_us) * 1e-6;
  std::printf("bundle: %s, %u futures x %u steps, %u work units per tick, memory %zu bytes\n", argv[1], dims.futures,
              dims.horizon, dims.tick_units, dims.memory_bytes);
  std::printf("kernels: %s\n", fs_kernels_name(kernels));
  std::printf("loop: %ld callbacks at %ld us (%.3f s of loop time, %.3f s wall), budget %ld units per call\n", calls,
              period_us, loop_seconds, elapsed, budget);
  std::printf("per-call cost (us): median %.2f  p99 %.2f  worst %.2f  worst after the first %ld calls %.2f\n",
              pct(0.5), pct(0.99), sorted.back(), skip, worst_warm);
  std::printf("per-call CPU time (us): median %.2f  p99 %.2f  worst %.2f\n", at(sorted_cpu, 0.5), at(sorted_cpu, 0.99),
              sorted_cpu.back());
  std::printf("verdicts: %ld (%.1f per second of loop time, one per %.2f callbacks), %ld warming up, %ld asked for help\n",
              verdicts, static_cast<double>(verdicts) / loop_seconds,
              verdicts > 0 ? static_cast<double>(calls) / static_cast<double>(verdicts) : 0.0, warming, asks);
  if (sleep) std::printf("late wake-ups: %ld of %ld\n", late, calls);
  if (check_step) {
    std::printf("step parity: %ld of %ld verdicts differ from fs_monitor_step\n", mismatches, verdicts);
    if (mismatches != 0) return 1;
  }
  return 0;
}
