//! What the tests need from outside the repository, and what happens when
//! it is missing: the test fails, saying what is missing and how to get
//! it, unless `RAYPACK_ALLOW_SKIP=1` is set (for a developer who knows what
//! is skipped; `.ci/run` never sets it). Messages go to stderr and to the
//! panic text, which libtest shows, not to stdout, which it hides.
#![allow(dead_code)]

use std::io::Write;
use std::path::{Path, PathBuf};

/// Set to 1 to let tests that need a missing resource pass (with a message).
pub const ALLOW_SKIP: &str = "RAYPACK_ALLOW_SKIP";
/// The shared scene folder, if not `../shared/scenes` next to the repository.
pub const SCENES_VAR: &str = "RAYPACK_SCENES";

const GET_SCENES: &str = "The shared scenes are the Khronos glTF sample models listed in INDEX.md \
    (https://github.com/KhronosGroup/glTF-Sample-Assets, Models/<name>/<variant>/...); put them in \
    ../shared/scenes next to the repository or point RAYPACK_SCENES at a copy";

/// Whether skipping was asked for explicitly.
pub fn skip_allowed() -> bool {
    std::env::var(ALLOW_SKIP).is_ok_and(|v| v == "1")
}

/// The running test's name (libtest names its thread after it).
fn current_test() -> String {
    std::thread::current().name().unwrap_or("this test").to_string()
}

/// Fails the calling test (or, with `RAYPACK_ALLOW_SKIP=1`, reports the skip
/// on stderr and returns None).
pub fn missing<T>(what: &str, how: &str) -> Option<T> {
    let test = current_test();
    if skip_allowed() {
        // Straight to stderr: libtest captures eprintln! of passing tests.
        let _ = writeln!(std::io::stderr(), "SKIPPED {test}: {what} ({ALLOW_SKIP}=1)");
        return None;
    }
    panic!("{test}: {what}. {how}. ({ALLOW_SKIP}=1 skips this test instead of failing it.)");
}

/// The shared scene folder: `$RAYPACK_SCENES`, else `../shared/scenes`
/// relative to the repository.
pub fn scenes_root() -> PathBuf {
    match std::env::var_os(SCENES_VAR) {
        Some(p) => PathBuf::from(p),
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/scenes"),
    }
}

/// The shared scene folder, which the calling test needs.
pub fn scenes_dir() -> Option<PathBuf> {
    let dir = scenes_root();
    if dir.is_dir() {
        Some(dir)
    } else {
        missing(&format!("needs the shared scene folder, and {} is absent", dir.display()), GET_SCENES)
    }
}

/// A file of the shared scenes (`rel` to the folder), which the calling
/// test needs.
pub fn scene_file(rel: &str) -> Option<PathBuf> {
    let path = scenes_dir()?.join(rel);
    if path.is_file() {
        Some(path)
    } else {
        missing(&format!("needs {}, which is absent from the shared scenes", path.display()), GET_SCENES)
    }
}
