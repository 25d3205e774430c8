//! Build script: gives lvrep's binaries, tests and benches an rpath to the
//! MuJoCo library folder, so they run without LD_LIBRARY_PATH, and checks that
//! `scripts/setup-mujoco.sh` has fetched what the build embeds.
//!
//! The rpath is emitted here rather than through a global `rustflags`, which
//! would change every dependency's flags and rebuild all of them.

use std::path::Path;

fn main() {
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    println!("cargo:rerun-if-env-changed=LVREP_GYM_ASSETS");
    let hint = "run `scripts/setup-mujoco.sh` (or `make setup-system`)";

    let Some(lib_dir) = std::env::var_os("MUJOCO_DYNAMIC_LINK_DIR") else {
        panic!("MUJOCO_DYNAMIC_LINK_DIR is not set: .cargo/config.toml sets it; {hint}");
    };
    let lib_dir = Path::new(&lib_dir);
    // The binary records `NEEDED libmujoco.so.3.17.0`, so that exact file
    // must sit in the rpath folder, not only the unversioned symlink.
    let soname = lib_dir.join("libmujoco.so.3.17.0");
    if !lib_dir.is_absolute() || !soname.is_file() {
        panic!("{} not found: {hint}", soname.display());
    }
    println!("cargo:rerun-if-changed={}", soname.display());
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib_dir.display());

    let Some(assets) = std::env::var_os("LVREP_GYM_ASSETS") else {
        panic!("LVREP_GYM_ASSETS is not set: .cargo/config.toml sets it; {hint}");
    };
    for xml in ["half_cheetah.xml", "hopper.xml", "walker2d_v5.xml", "ant.xml"] {
        let path = Path::new(&assets).join(xml);
        if !path.is_file() {
            panic!("{} not found: {hint}", path.display());
        }
    }
}
