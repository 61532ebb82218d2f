//! Process set-up shared by the binaries.

/// Makes sure libgomp (libtorch's OpenMP runtime) was started with `OMP_WAIT_POLICY=PASSIVE`.
///
/// Idle OpenMP workers otherwise spin, and on a small, shared CPU that made small libtorch ops
/// 100-300x slower (measured on the 2-core development machine). libgomp reads the variable when
/// it is loaded, before `main`, so setting it here would be too late: when it is unset the
/// process re-executes itself with it set (Unix only; a user's own value is kept).
pub fn ensure_passive_omp() {
    if std::env::var_os("OMP_WAIT_POLICY").is_some() {
        return;
    }
    #[cfg(unix)]
    {
        use std::os::unix::process::CommandExt;
        if let Ok(exe) = std::env::current_exe() {
            let err = std::process::Command::new(exe)
                .args(std::env::args_os().skip(1))
                .env("OMP_WAIT_POLICY", "PASSIVE")
                .exec();
            // `exec` returns only on failure: go on with the spinning default.
            eprintln!("warning: could not re-execute with OMP_WAIT_POLICY=PASSIVE: {err}");
        }
    }
}
