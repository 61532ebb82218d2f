//! Shared by every crate that links libtorch: torch-sys gives binaries no rpath, so test
//! binaries and `cargo run` would not find `libtorch_cpu.so` without LD_LIBRARY_PATH.
//! `LIBTORCH` comes from `.cargo/config.toml` (`[env]`, relative to the workspace root).
fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    if let Ok(dir) = std::env::var("LIBTORCH") {
        let lib = std::path::Path::new(&dir).join("lib");
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
        // libtorch_cpu also needs the CUDA runtime and CUPTI from the nvidia wheels.
        let site = std::path::Path::new(&dir)
            .parent()
            .map(|p| p.join("nvidia"));
        if let Some(site) = site {
            for sub in ["cuda_runtime/lib", "cuda_cupti/lib", "cu13/lib"] {
                let p = site.join(sub);
                if p.is_dir() {
                    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", p.display());
                }
            }
        }
    }
    // MuJoCo (feature `gbc-envs/mujoco`): `.mujoco/lib` from `.cargo/config.toml`, provisioned by
    // `cargo gbc setup`; mujoco-rs links it dynamically and, like torch-sys, sets no rpath.
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR")
        && std::path::Path::new(&dir).is_dir()
    {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
