//! Gives every binary and test of this package an rpath to MuJoCo, since
//! `LD_LIBRARY_PATH` from `.cargo/config.toml` does not reach run time.

fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
