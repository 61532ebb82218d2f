//! Process set-up shared by the binaries.

/// Makes sure libtorch's runtimes were started with `OMP_WAIT_POLICY=PASSIVE` and
/// `MKL_CBWR=AUTO,STRICT`.
///
/// Idle OpenMP workers otherwise spin, and on a small, shared CPU that made small libtorch ops
/// 100-300x slower (measured on the 2-core development machine); and MKL otherwise splits
/// large matrix products differently per thread count, so gradients (and a whole training run)
/// would depend on it. Both libraries read their variables when loaded, before `main`, so
/// setting them here would be too late: when either is unset the process re-executes itself
/// with them set (Unix only; a user's own values are kept).
pub fn ensure_passive_omp() {
    let omp = std::env::var_os("OMP_WAIT_POLICY").is_none();
    let mkl = std::env::var_os("MKL_CBWR").is_none();
    if !omp && !mkl {
        return;
    }
    #[cfg(unix)]
    {
        use std::os::unix::process::CommandExt;
        if let Ok(exe) = std::env::current_exe() {
            let mut cmd = std::process::Command::new(exe);
            cmd.args(std::env::args_os().skip(1));
            if omp {
                cmd.env("OMP_WAIT_POLICY", "PASSIVE");
            }
            if mkl {
                cmd.env("MKL_CBWR", "AUTO,STRICT");
            }
            let err = cmd.exec();
            // `exec` returns only on failure: go on with the spinning default.
            eprintln!("warning: could not re-execute with OMP_WAIT_POLICY/MKL_CBWR set: {err}");
        }
    }
}

/// Keeps freed memory in the process instead of handing it back to the kernel (glibc only;
/// elsewhere a no-op).
///
/// glibc serves allocations above its mmap threshold (128 KiB, adapting up to 32 MiB) with
/// fresh `mmap`s and unmaps them on free, and trims the heap top above 128 KiB; libtorch's CPU
/// allocator has no cache of its own. A training step allocates and frees the same large
/// activations over and over, so every one came back as new pages the kernel had to fault in
/// and zero: 18 % of a PPO update of the MMTransformer in the kernel (`perf`, clear_page and
/// page faults). Here large blocks come from the heap (`M_MMAP_MAX` 0) and the heap is trimmed
/// only above 2 GiB: the same update 48.7 -> 30.5 s on one thread (measured, 2-core EPYC), at
/// a higher resident high-water mark (1.8 -> 2.1 GB in that benchmark). Call it first in
/// `main`, before large allocations; it changes nothing that was already allocated.
pub fn tune_allocator() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: `mallopt` only sets allocator parameters; it is thread-safe in glibc.
    unsafe {
        libc::mallopt(libc::M_MMAP_MAX, 0);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
    }
}
