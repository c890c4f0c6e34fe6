// Embed libtorch's lib directory as an rpath so that binaries and tests find libtorch_cpu.so
// at run time without LD_LIBRARY_PATH (torch-sys exports the directory it linked against), and
// compile the libtorch calls tch does not wrap (csrc/conv_relu.cpp, csrc/quantized_conv.cpp) against the same
// libtorch's headers.
fn main() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    println!("cargo:rerun-if-env-changed=LIBTORCH_CXX11_ABI");
    println!("cargo:rerun-if-changed=csrc/conv_relu.cpp");
    println!("cargo:rerun-if-changed=csrc/quantized_conv.cpp");
    println!("cargo:rerun-if-changed=csrc/shim_error.h");
    let lib = std::env::var("DEP_TCH_LIBTORCH_LIB").expect("torch-sys exports the libtorch it linked against (DEP_TCH_LIBTORCH_LIB)");
    let lib = std::fs::canonicalize(&lib).unwrap_or_else(|e| panic!("libtorch lib directory {lib}: {e}"));
    println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
    let include = lib.parent().expect("libtorch/lib has a parent").join("include");
    // The ABI torch-sys assumes for a LIBTORCH folder unless told otherwise (PyTorch's wheels).
    let abi = std::env::var("LIBTORCH_CXX11_ABI").unwrap_or_else(|_| "1".into());
    cc::Build::new()
        .cpp(true)
        .file("csrc/conv_relu.cpp")
        .file("csrc/quantized_conv.cpp")
        .include(&include)
        .flag("-std=c++20")
        .flag(format!("-D_GLIBCXX_USE_CXX11_ABI={abi}"))
        .flag("-DGLOG_USE_GLOG_EXPORT")
        .flag_if_supported("-Wno-unused-parameter")
        .warnings(false)
        .compile("grasp_conv_relu");
}
