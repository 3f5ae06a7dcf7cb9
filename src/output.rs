//! Output folders that appear whole or not at all: a command writes into a hidden
//! staging folder beside the target and renames it into place only when everything is
//! written, so an interrupted or failed run never leaves a folder that looks finished.

use std::path::Path;

use anyhow::{bail, Context, Result};

/// Runs `build` on a fresh staging folder and moves it to `out` when `build` succeeds.
/// `out` must not exist or be empty, unless `force` allows replacing it.
pub fn staged_dir<T>(out: &Path, force: bool, build: impl FnOnce(&Path) -> Result<T>) -> Result<T> {
    if out.exists() {
        if !out.is_dir() {
            bail!("{} exists and is not a folder", out.display());
        }
        let non_empty =
            std::fs::read_dir(out).with_context(|| format!("cannot read {}", out.display()))?.next().is_some();
        if non_empty && !force {
            bail!("{} is not empty: choose another folder or pass --force to replace it", out.display());
        }
    }
    let parent = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).with_context(|| format!("cannot create {}", parent.display()))?;
    let name = out.file_name().context("the output folder has no name")?.to_string_lossy();
    let staging = parent.join(format!(".{name}.partial-{}", std::process::id()));
    if staging.exists() {
        std::fs::remove_dir_all(&staging)?;
    }
    std::fs::create_dir(&staging)
        .with_context(|| format!("cannot write to {}: check permissions", parent.display()))?;
    match build(&staging) {
        Ok(value) => {
            if out.exists() {
                std::fs::remove_dir_all(out).with_context(|| format!("cannot replace {}", out.display()))?;
            }
            std::fs::rename(&staging, out)
                .with_context(|| format!("cannot move the finished output to {}", out.display()))?;
            Ok(value)
        }
        Err(e) => {
            let _ = std::fs::remove_dir_all(&staging);
            Err(e)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failed_build_leaves_nothing_and_a_good_one_lands_whole() {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("result");
        let err: Result<()> = staged_dir(&out, false, |d| {
            std::fs::write(d.join("half"), "x")?;
            bail!("boom")
        });
        assert!(err.is_err());
        assert!(!out.exists());
        assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0, "no staging folder left");
        staged_dir(&out, false, |d| Ok(std::fs::write(d.join("whole"), "y")?)).unwrap();
        assert!(out.join("whole").exists());
        let refused = staged_dir(&out, false, |_| Ok(())).unwrap_err().to_string();
        assert!(refused.contains("--force"), "{refused}");
        staged_dir(&out, true, |d| Ok(std::fs::write(d.join("new"), "z")?)).unwrap();
        assert!(out.join("new").exists() && !out.join("whole").exists());
    }
}
