//! Output folders that appear whole or not at all: a command writes into a hidden
//! staging folder beside the target and renames it into place only when everything is
//! written, so an interrupted or failed run never leaves a folder that looks finished.
//!
//! Replacing an earlier output (`--force`) moves the old folder aside, moves the new one
//! in, and only then deletes the old one, so there is no moment at which neither exists
//! under its own name or beside it. Only a folder that looks like an earlier output of
//! the same command (its marker file at the top) is replaced, and never one that is,
//! holds or lies inside one of the command's inputs.

use std::path::{Component, Path, PathBuf};

use anyhow::{bail, Context, Result};

/// What a command is about to write, for the checks before anything is touched.
#[derive(Debug, Clone, Copy)]
pub struct Target<'a> {
    /// The output folder.
    pub out: &'a Path,
    /// Replace a non-empty `out` (if it holds `marker`).
    pub force: bool,
    /// The command, for messages (`fit`).
    pub command: &'a str,
    /// A file at the top of every finished output of `command` (`report.json`).
    pub marker: &'a str,
    /// What the command reads, each with the flag that named it: `out` may not be,
    /// contain or lie inside any of them.
    pub inputs: &'a [(&'a str, &'a Path)],
}

/// `path` made absolute with every existing part resolved (symbolic links, `..`); the
/// parts that do not exist yet are appended as written, `.` and `..` applied.
pub fn resolved(path: &Path) -> Result<PathBuf> {
    let path = if path.is_absolute() {
        path.to_path_buf()
    } else {
        std::env::current_dir().context("cannot read the current folder")?.join(path)
    };
    let parts: Vec<Component> = path.components().collect();
    for k in (1..=parts.len()).rev() {
        let prefix: PathBuf = parts[..k].iter().collect();
        if let Ok(mut real) = prefix.canonicalize() {
            for part in &parts[k..] {
                match part {
                    Component::ParentDir => {
                        real.pop();
                    }
                    Component::Normal(name) => real.push(name),
                    _ => {}
                }
            }
            return Ok(real);
        }
    }
    Ok(path)
}

/// Refuses an output that is, contains or lies inside one of `inputs` (flag, path),
/// naming both. Paths are compared resolved, so `a/../b` and links are seen through.
pub fn refuse_overlap(out: &Path, inputs: &[(&str, &Path)]) -> Result<()> {
    let o = resolved(out)?;
    for (flag, input) in inputs {
        let i = resolved(input)?;
        let how = if o == i {
            "is"
        } else if i.starts_with(&o) {
            "contains"
        } else if o.starts_with(&i) {
            "lies inside"
        } else {
            continue;
        };
        bail!(
            "the output {} {how} the input {} ({flag}): an output may not overlap what the command reads \
             (a later --force would delete it); choose an output outside it",
            out.display(),
            input.display()
        );
    }
    Ok(())
}

/// Runs `build` on a fresh staging folder and moves it to `target.out` when `build`
/// succeeds. `out` must not exist or be empty, unless `force` allows replacing an earlier
/// output of the same command (one holding `marker`); it may never overlap an input.
pub fn staged_dir<T>(target: &Target, build: impl FnOnce(&Path) -> Result<T>) -> Result<T> {
    let out = target.out;
    refuse_overlap(out, target.inputs)?;
    check_replaceable(target)?;
    let parent = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).with_context(|| format!("cannot create {}", parent.display()))?;
    let name = out.file_name().context("the output folder has no name")?.to_string_lossy().into_owned();
    remove_stale_staging(parent, &name);
    warn_of_interrupted_replacements(parent, &name);
    let staging = fresh_staging(parent, &name)?;
    let value = match build(&staging) {
        Ok(value) => value,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&staging);
            return Err(e);
        }
    };
    // Checked again: the folder may have appeared, or changed, while the command ran.
    // Without --force, a rename onto a folder that is not empty fails by itself.
    let moved = if target.force && out.symlink_metadata().is_ok() {
        check_replaceable(target).and_then(|()| replace(&staging, out, parent, &name))
    } else {
        move_in(&staging, out)
    };
    match moved {
        Ok(()) => Ok(value),
        Err(e) if staging.exists() => {
            Err(e.context(format!("the finished output is kept at {}; move it yourself", staging.display())))
        }
        Err(e) => Err(e),
    }
}

/// What may be at `target.out`: nothing, an empty folder, or with `force` an earlier
/// output of the same command (its marker at the top). Never a link: replacing it would
/// put a folder in the link's place and leave what it points to as it was.
fn check_replaceable(target: &Target) -> Result<()> {
    let out = target.out;
    let Ok(meta) = out.symlink_metadata() else { return Ok(()) };
    if meta.file_type().is_symlink() {
        bail!("{} is a symbolic link: give the folder it points to, or another folder", out.display());
    }
    if !meta.is_dir() {
        bail!("{} exists and is not a folder", out.display());
    }
    let non_empty = std::fs::read_dir(out).with_context(|| format!("cannot read {}", out.display()))?.next().is_some();
    if non_empty && !target.force {
        bail!("{} is not empty: choose another folder or pass --force to replace it", out.display());
    }
    if non_empty && !out.join(target.marker).is_file() {
        bail!(
            "{} is not an earlier output of `facesynth {}` (it has no {} at its top level), so --force \
             will not replace it: choose another folder, or empty or remove it yourself",
            out.display(),
            target.command,
            target.marker
        );
    }
    Ok(())
}

/// A new staging folder `.NAME.partial-PID-NANOS`, unique even when a PID is reused (a
/// container's PID 1 after a crash), so no earlier run's staging folder is ever reused.
fn fresh_staging(parent: &Path, name: &str) -> Result<PathBuf> {
    let pid = std::process::id();
    let mut nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos());
    loop {
        let staging = parent.join(format!(".{name}.partial-{pid}-{nanos}"));
        match std::fs::create_dir(&staging) {
            Ok(()) => return Ok(staging),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => nanos += 1,
            Err(e) => {
                return Err(e).with_context(|| format!("cannot write to {}: check permissions", parent.display()))
            }
        }
    }
}

/// Names the folders a replacement left when it was interrupted between its two renames
/// (`.NAME.replaced-PID`: the previous output), which nothing else would report.
fn warn_of_interrupted_replacements(parent: &Path, name: &str) {
    let prefix = format!(".{name}.replaced-");
    let Ok(entries) = std::fs::read_dir(parent) else { return };
    for entry in entries.flatten() {
        if entry.file_name().to_str().is_some_and(|n| n.starts_with(&prefix)) {
            eprintln!(
                "warning: {} holds an earlier output of {} left by an interrupted replacement; \
                 move it back or remove it",
                entry.path().display(),
                name
            );
        }
    }
}

fn move_in(staging: &Path, out: &Path) -> Result<()> {
    std::fs::rename(staging, out).with_context(|| format!("cannot move the finished output to {}", out.display()))
}

/// Puts `staging` in the place of the existing folder `out`: the old one goes aside
/// first, and comes back if the new one cannot be moved in.
fn replace(staging: &Path, out: &Path, parent: &Path, name: &str) -> Result<()> {
    let pid = std::process::id();
    let aside = (0..)
        .map(|k| {
            parent.join(if k == 0 { format!(".{name}.replaced-{pid}") } else { format!(".{name}.replaced-{pid}-{k}") })
        })
        .find(|p| !p.exists() && p.symlink_metadata().is_err())
        .expect("some free name");
    std::fs::rename(out, &aside)
        .with_context(|| format!("cannot replace {}: cannot move it aside to {}", out.display(), aside.display()))?;
    if let Err(e) = std::fs::rename(staging, out) {
        let kept = match std::fs::rename(&aside, out) {
            Ok(()) => format!("{} is left as it was", out.display()),
            Err(_) => format!("the old output is kept at {}", aside.display()),
        };
        return Err(e).with_context(|| format!("cannot move the finished output to {} ({kept})", out.display()));
    }
    if let Err(e) = std::fs::remove_dir_all(&aside) {
        eprintln!("warning: the old output moved aside to {} could not be removed: {e}", aside.display());
    }
    Ok(())
}

/// Whether process `pid` may still be running. Only Linux can tell (by `/proc`); anywhere
/// else, or without `/proc`, every process counts as running.
fn may_be_running(pid: u32) -> bool {
    if !cfg!(target_os = "linux") || !Path::new("/proc/self").exists() {
        return true;
    }
    Path::new("/proc").join(pid.to_string()).exists()
}

/// A staging folder untouched for this long belongs to no running command: fits and
/// builds write into theirs every few seconds.
const STALE_AFTER: std::time::Duration = std::time::Duration::from_secs(3600);

/// Removes `.NAME.partial-PID-…` staging folders beside the output left by runs that
/// died: the PID is not running here *and* the folder has not changed for an hour (a
/// PID says nothing about a run in another PID namespace on a shared volume). Kept, too,
/// when that run was in the middle of a replacement (a `.NAME.replaced-PID` beside it),
/// where the staging folder may be the newest output.
fn remove_stale_staging(parent: &Path, name: &str) {
    let prefix = format!(".{name}.partial-");
    let Ok(entries) = std::fs::read_dir(parent) else { return };
    for entry in entries.flatten() {
        let file_name = entry.file_name();
        let Some(pid) = file_name
            .to_str()
            .and_then(|n| n.strip_prefix(&prefix))
            .and_then(|rest| rest.split('-').next())
            .and_then(|p| p.parse::<u32>().ok())
        else {
            continue;
        };
        let Ok(meta) = entry.metadata() else { continue };
        let untouched = meta.modified().ok().and_then(|m| m.elapsed().ok()).is_some_and(|age| age >= STALE_AFTER);
        if pid == std::process::id() || !meta.is_dir() || !untouched || may_be_running(pid) {
            continue;
        }
        if parent.join(format!(".{name}.replaced-{pid}")).symlink_metadata().is_ok() {
            continue;
        }
        let _ = std::fs::remove_dir_all(entry.path());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn target<'a>(out: &'a Path, force: bool, inputs: &'a [(&'a str, &'a Path)]) -> Target<'a> {
        Target { out, force, command: "test", marker: "done.json", inputs }
    }

    fn finished(d: &Path, file: &str) -> Result<()> {
        std::fs::write(d.join("done.json"), "{}")?;
        Ok(std::fs::write(d.join(file), "x")?)
    }

    #[test]
    fn a_failed_build_leaves_nothing_and_a_good_one_lands_whole() {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("result");
        let err: Result<()> = staged_dir(&target(&out, false, &[]), |d| {
            std::fs::write(d.join("half"), "x")?;
            bail!("boom")
        });
        assert!(err.is_err());
        assert!(!out.exists());
        assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 0, "no staging folder left");
        staged_dir(&target(&out, false, &[]), |d| finished(d, "whole")).unwrap();
        assert!(out.join("whole").exists());
        let refused = staged_dir(&target(&out, false, &[]), |_| Ok(())).unwrap_err().to_string();
        assert!(refused.contains("--force"), "{refused}");
        staged_dir(&target(&out, true, &[]), |d| finished(d, "new")).unwrap();
        assert!(out.join("new").exists() && !out.join("whole").exists());
        assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 1, "nothing left beside the output");
    }

    /// H2: the old output is moved aside, not deleted, before the new one goes in; if the
    /// new one cannot be moved in, the old one is back in its place.
    #[test]
    fn a_replacement_that_cannot_move_in_keeps_the_old_output() {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("result");
        staged_dir(&target(&out, false, &[]), |d| finished(d, "old")).unwrap();
        // The build succeeds but its staging folder is gone, so moving it in fails.
        let err = staged_dir(&target(&out, true, &[]), |d| Ok(std::fs::remove_dir_all(d)?)).unwrap_err();
        assert!(format!("{err:#}").contains("left as it was"), "{err:#}");
        assert!(out.join("old").is_file(), "the old output was lost");
        assert_eq!(std::fs::read_dir(tmp.path()).unwrap().count(), 1, "nothing left beside the output");
    }

    /// H1: an output that is, holds or lies inside an input is refused, naming both, with
    /// or without --force; and --force replaces only an earlier output of the command.
    #[test]
    fn inputs_and_foreign_folders_are_never_replaced() {
        let tmp = tempfile::tempdir().unwrap();
        let anc = tmp.path().join("anc");
        let pop = anc.join("data/pop");
        std::fs::create_dir_all(&pop).unwrap();
        std::fs::write(pop.join("population.json"), "{}").unwrap();
        std::fs::write(anc.join("done.json"), "{}").unwrap();
        let inputs = [("--population", pop.as_path())];
        let dotted = pop.join("../pop");
        for (out, how) in [(&anc, "contains"), (&pop, "is"), (&dotted, "is"), (&pop.join("fits"), "lies inside")] {
            for force in [false, true] {
                let e = staged_dir(&target(out, force, &inputs), |d| finished(d, "x")).unwrap_err().to_string();
                assert!(e.contains(how) && e.contains(&out.display().to_string()), "{e}");
                assert!(e.contains(&pop.display().to_string()) && e.contains("--population"), "{e}");
            }
        }
        assert!(pop.join("population.json").is_file());

        let theirs = tmp.path().join("theirs");
        std::fs::create_dir(&theirs).unwrap();
        std::fs::write(theirs.join("notes.txt"), "mine").unwrap();
        let e = staged_dir(&target(&theirs, true, &[]), |d| finished(d, "x")).unwrap_err().to_string();
        assert!(e.contains("theirs") && e.contains("done.json") && e.contains("facesynth test"), "{e}");
        assert!(theirs.join("notes.txt").is_file());
    }

    #[test]
    fn stale_staging_of_dead_runs_is_removed_and_live_or_mid_replacement_kept() {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("result");
        // A PID above the kernel's maximum (4194304) is never running.
        let dead = tmp.path().join(".result.partial-999999999-1");
        let dead_recent = tmp.path().join(".result.partial-999999997-1");
        let swapping = tmp.path().join(".result.partial-999999998-1");
        let aside = tmp.path().join(".result.replaced-999999998");
        let live = tmp.path().join(".result.partial-1-1");
        let other = tmp.path().join(".other.partial-999999999-1");
        let two_hours_ago = std::time::SystemTime::now() - std::time::Duration::from_secs(7200);
        for d in [&dead, &dead_recent, &swapping, &aside, &live, &other] {
            std::fs::create_dir(d).unwrap();
            if d != &dead_recent {
                std::fs::File::open(d).unwrap().set_modified(two_hours_ago).unwrap();
            }
        }
        staged_dir(&target(&out, false, &[]), |d| finished(d, "x")).unwrap();
        assert_eq!(!dead.exists(), cfg!(target_os = "linux") && Path::new("/proc/self").exists());
        assert!(dead_recent.exists(), "a staging folder changed within the hour may belong to a live run elsewhere");
        assert!(swapping.exists() && aside.exists() && live.exists() && other.exists());
    }

    #[test]
    fn an_output_that_appears_while_the_command_runs_is_not_replaced() {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("result");
        let err = staged_dir(&target(&out, false, &[]), |d| {
            std::fs::create_dir(&out)?;
            std::fs::write(out.join("thesis.tex"), "precious")?;
            finished(d, "x")
        })
        .unwrap_err();
        let e = format!("{err:#}");
        assert_eq!(std::fs::read(out.join("thesis.tex")).unwrap(), b"precious");
        assert!(e.contains("the finished output is kept at"), "{e}");
        let kept: Vec<_> = std::fs::read_dir(tmp.path())
            .unwrap()
            .flatten()
            .filter(|e| e.file_name().to_string_lossy().starts_with(".result.partial-"))
            .collect();
        assert_eq!(kept.len(), 1, "{e}");
        assert!(kept[0].path().join("x").exists() && e.contains(&kept[0].path().display().to_string()), "{e}");
        // With --force, a folder that appeared without the marker is not replaced either.
        let out2 = tmp.path().join("result2");
        let err = staged_dir(&target(&out2, true, &[]), |d| {
            std::fs::create_dir(&out2)?;
            std::fs::write(out2.join("notes"), "mine")?;
            finished(d, "y")
        })
        .unwrap_err();
        assert!(format!("{err:#}").contains("is not an earlier output"), "{err:#}");
        assert_eq!(std::fs::read(out2.join("notes")).unwrap(), b"mine");
    }

    #[test]
    fn a_symbolic_link_is_not_replaced_by_a_folder() {
        let tmp = tempfile::tempdir().unwrap();
        let real = tmp.path().join("real");
        std::fs::create_dir(&real).unwrap();
        finished(&real, "old").unwrap();
        let link = tmp.path().join("link");
        std::os::unix::fs::symlink(&real, &link).unwrap();
        let e = staged_dir(&target(&link, true, &[]), |d| finished(d, "new")).unwrap_err().to_string();
        assert!(e.contains("is a symbolic link"), "{e}");
        assert!(link.symlink_metadata().unwrap().file_type().is_symlink() && real.join("old").exists());
    }
}
