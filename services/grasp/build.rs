// Embed libtorch's lib directory as an rpath so that binaries and tests find libtorch_cpu.so
// at run time without LD_LIBRARY_PATH. torch-sys exports the directory it linked against.
// Also record the git revision, which every pipeline run writes into its metadata.
fn main() {
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    if let Ok(lib) = std::env::var("DEP_TCH_LIBTORCH_LIB") {
        let lib = std::fs::canonicalize(&lib).map(|p| p.display().to_string()).unwrap_or(lib);
        println!("cargo:rustc-link-arg=-Wl,-rpath,{lib}");
    }
    let rev = std::process::Command::new("git")
        .args(["rev-parse", "--short=12", "HEAD"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string());
    if let Some(rev) = rev {
        println!("cargo:rustc-env=GRASP_REVISION={rev}");
    }
    // Rerun when HEAD moves (a commit, a checkout): otherwise the revision stays the one of the
    // first build. HEAD names the branch; the branch's ref file (or packed-refs) moves on commit.
    let git_dir = std::process::Command::new("git")
        .args(["rev-parse", "--absolute-git-dir"])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| std::path::PathBuf::from(String::from_utf8_lossy(&o.stdout).trim()));
    if let Some(dir) = git_dir {
        println!("cargo:rerun-if-changed={}", dir.join("HEAD").display());
        // Only files that exist: cargo reruns a script every build for a missing one.
        let head = std::fs::read_to_string(dir.join("HEAD")).unwrap_or_default();
        let branch = head.strip_prefix("ref: ").map(|r| dir.join(r.trim()));
        for f in [Some(dir.join("packed-refs")), branch].into_iter().flatten().filter(|f| f.is_file()) {
            println!("cargo:rerun-if-changed={}", f.display());
        }
    }
}
