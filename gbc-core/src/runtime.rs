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
