//! Link settings of the extension module.
//!
//! `libmujoco.so.3.17.0` is found next to the `mujoco` wheel installed in the same
//! `site-packages` (`bppo/_native.abi3.so` -> `../mujoco/`); the package also imports `mujoco`
//! first, which loads the same library. Test binaries of this crate link libpython.
fn main() {
    println!("cargo:rustc-link-arg-cdylib=-Wl,-rpath,$ORIGIN/../mujoco");
    pyo3_build_config::add_libpython_rpath_link_args();
}
