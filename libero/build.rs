//! Lets this package's test and example binaries find MuJoCo at run time:
//! an rpath to the folder mujoco-rs links against (`.cargo/config.toml`
//! sets it for builds from the clone), since cargo's `[env]` does not reach
//! a binary once it runs.

fn main() {
    println!("cargo::rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    if let Ok(dir) = std::env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        println!("cargo::rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
