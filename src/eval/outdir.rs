//! Output folders written safely (issue 13): a run writes into a fresh
//! temporary folder next to the destination (created exclusively, with an
//! unpredictable name, by the `tempfile` crate) and the folder is renamed
//! into place at the end, so a failed or interrupted run leaves nothing at
//! the destination and never a mix of two runs.
//!
//! The destination may be missing or an empty folder. A non-empty folder is
//! refused unless `--force`, and then only when it is a focalpose output:
//! it holds a manifest ([`MANIFEST`]) listing every file the earlier run
//! wrote, and nothing else. The old folder is moved aside, the new one
//! renamed into place, and the old one removed. A symlink, a file, a device
//! or a folder that holds (or is) an input of the run is refused.
//!
//! SIGINT and SIGTERM ([`install_signal_handlers`]) set a flag the loops
//! check ([`interrupted`]); the run then stops with an error, the temporary
//! folder is removed, and a rerun starts clean. A second signal ends the
//! process at once (exit 130).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

use serde_json::{json, Value};

use crate::{Error, Result};

/// The manifest file of an output folder: `{"tool": "focalpose",
/// "files": [relative paths]}`.
pub const MANIFEST: &str = ".focalpose-manifest.json";

static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();

fn flag() -> &'static Arc<AtomicBool> {
    FLAG.get_or_init(|| Arc::new(AtomicBool::new(false)))
}

/// Route SIGINT and SIGTERM to the interrupt flag (a second signal exits
/// with status 130 at once).
pub fn install_signal_handlers() -> Result<()> {
    #[cfg(unix)]
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        let f = flag().clone();
        signal_hook::flag::register_conditional_shutdown(sig, 130, f.clone())
            .and_then(|_| signal_hook::flag::register(sig, f))
            .map_err(|e| Error::io("signal handler", e))?;
    }
    Ok(())
}

/// True once SIGINT or SIGTERM arrived.
pub fn interrupted() -> bool {
    flag().load(Ordering::Relaxed)
}

/// An error when interrupted (`what` names the run).
pub fn check_interrupted(what: &str) -> Result<()> {
    if interrupted() {
        return Err(Error::invalid(
            what,
            "interrupted by a signal (SIGINT/SIGTERM): temporary files removed, nothing written",
        ));
    }
    Ok(())
}

/// Every file under `dir`, relative, sorted (symlinks listed as files).
fn list_files(dir: &Path) -> Result<Vec<String>> {
    fn walk(base: &Path, d: &Path, out: &mut Vec<String>) -> Result<()> {
        for e in std::fs::read_dir(d).map_err(|e| Error::io(d, e))? {
            let e = e.map_err(|e| Error::io(d, e))?;
            let p = e.path();
            let ft = e.file_type().map_err(|e| Error::io(&p, e))?;
            if ft.is_dir() {
                walk(base, &p, out)?;
            } else {
                let rel = p.strip_prefix(base).unwrap_or(&p);
                out.push(rel.to_string_lossy().into_owned());
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out)?;
    out.sort();
    Ok(out)
}

/// The files a manifest lists.
fn read_manifest(dir: &Path) -> Result<Vec<String>> {
    let p = dir.join(MANIFEST);
    let text = crate::io::fs::read_json_text(&p)?;
    let v: Value = serde_json::from_str(&text)
        .map_err(|e| Error::format(p.display().to_string(), e.to_string()))?;
    let files = v
        .get("files")
        .and_then(Value::as_array)
        .filter(|_| v.get("tool").and_then(Value::as_str) == Some("focalpose"))
        .ok_or_else(|| Error::format(p.display().to_string(), "not a focalpose manifest"))?;
    files
        .iter()
        .map(|f| {
            f.as_str().map(str::to_string).ok_or_else(|| {
                Error::format(p.display().to_string(), "a file name is not a string")
            })
        })
        .collect()
}

/// Whether `dest` may be replaced: missing, an empty folder, or (with
/// `force`) a folder holding exactly the files of its manifest.
fn check_replaceable(flag: &str, dest: &Path, force: bool) -> Result<bool> {
    let meta = match std::fs::symlink_metadata(dest) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(false),
        Err(e) => return Err(Error::io(dest, e)),
    };
    if !meta.file_type().is_dir() {
        return Err(Error::invalid(
            flag,
            format!(
                "{} exists and is not a folder (a symlink, a file or a device): refusing to replace it",
                dest.display()
            ),
        ));
    }
    let present = list_files(dest)?;
    if present.is_empty() {
        return Ok(true);
    }
    if !force {
        return Err(Error::invalid(
            flag,
            format!(
                "{} is not empty ({} file(s)); use --force to replace an earlier focalpose output, or choose another folder",
                dest.display(),
                present.len()
            ),
        ));
    }
    if !dest.join(MANIFEST).exists() {
        return Err(Error::invalid(
            flag,
            format!(
                "{} has no {MANIFEST}: not a focalpose output folder, refusing to clear it even with --force",
                dest.display()
            ),
        ));
    }
    let owned = read_manifest(dest)?;
    if let Some(f) = present
        .iter()
        .find(|f| f.as_str() != MANIFEST && !owned.contains(f))
    {
        return Err(Error::invalid(
            flag,
            format!(
                "{} holds {f}, which the earlier run did not write: refusing to clear it (remove it or choose another folder)",
                dest.display()
            ),
        ));
    }
    Ok(true)
}

/// An output folder being written (module doc).
pub struct OutDir {
    flag: String,
    dest: PathBuf,
    force: bool,
    /// The folder that holds the destination and the temporary folder.
    parent: PathBuf,
    /// `None` once committed.
    tmp: Option<tempfile::TempDir>,
    /// The highest folder above the destination that [`OutDir::prepare`]
    /// created (its parents were missing): a run that ends without a
    /// commit removes it again, so a refused or failed run leaves no empty
    /// folders behind either.
    created: Option<PathBuf>,
}

impl OutDir {
    /// Check `dest` (option `flag`) and create the temporary folder beside
    /// it. `inputs` are paths the run reads: `dest` may not be one of them,
    /// nor a folder that holds one.
    pub fn prepare(flag: &str, dest: &Path, force: bool, inputs: &[&Path]) -> Result<OutDir> {
        if dest.file_name().is_none() {
            return Err(Error::invalid(
                flag,
                format!("{} has no folder name", dest.display()),
            ));
        }
        let abs_dest = std::path::absolute(dest).map_err(|e| Error::io(dest, e))?;
        for i in inputs {
            let abs_in = std::path::absolute(i).map_err(|e| Error::io(i, e))?;
            let canon = |p: &Path| p.canonicalize().unwrap_or_else(|_| p.to_path_buf());
            if crate::io::fs::same_file(dest, i) || canon(&abs_in).starts_with(canon(&abs_dest)) {
                return Err(Error::invalid(
                    flag,
                    format!(
                        "{} is or holds the input {}: refusing to write over an input",
                        dest.display(),
                        i.display()
                    ),
                ));
            }
        }
        check_replaceable(flag, dest, force)?;
        let parent = match dest.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let created = parent
            .ancestors()
            .take_while(|a| !a.as_os_str().is_empty() && std::fs::symlink_metadata(a).is_err())
            .last()
            .map(Path::to_path_buf);
        let made = std::fs::create_dir_all(&parent).map_err(|e| Error::io(&parent, e));
        let name = dest.file_name().unwrap_or_default().to_string_lossy();
        let tmp = made.and_then(|()| {
            tempfile::Builder::new()
                .prefix(&format!(".{name}.focalpose-"))
                .tempdir_in(&parent)
                .map_err(|e| Error::io(&parent, e))
        });
        match tmp {
            Ok(tmp) => Ok(OutDir {
                flag: flag.to_string(),
                dest: dest.to_path_buf(),
                force,
                parent,
                tmp: Some(tmp),
                created,
            }),
            Err(e) => {
                remove_created(&parent, created.as_deref());
                Err(e)
            }
        }
    }

    /// The folder to write into (renamed to the destination by
    /// [`OutDir::commit`]).
    pub fn path(&self) -> &Path {
        self.tmp().path()
    }

    fn tmp(&self) -> &tempfile::TempDir {
        self.tmp
            .as_ref()
            .expect("an output folder not yet committed")
    }

    /// The final destination.
    pub fn dest(&self) -> &Path {
        &self.dest
    }

    /// Record the manifest and rename the folder into place (replacing a
    /// replaceable destination, checked again now).
    pub fn commit(mut self) -> Result<()> {
        check_interrupted("output")?;
        let files = list_files(self.path())?;
        let manifest = json!({"tool": "focalpose", "files": files});
        crate::io::fs::write_atomic(
            &self.path().join(MANIFEST),
            format!("{manifest:#}\n").as_bytes(),
        )?;
        let exists = check_replaceable(&self.flag, &self.dest, self.force)?;
        let parent = &self.parent;
        let old = if exists {
            let aside = tempfile::Builder::new()
                .prefix(".focalpose-old-")
                .tempdir_in(parent)
                .map_err(|e| Error::io(parent, e))?;
            let aside = aside.keep();
            std::fs::rename(&self.dest, &aside).map_err(|e| Error::io(&self.dest, e))?;
            Some(aside)
        } else {
            None
        };
        let tmp = self
            .tmp
            .take()
            .expect("an output folder not yet committed")
            .keep();
        if let Err(e) = std::fs::rename(&tmp, &self.dest) {
            // Put the old folder back; the new one stays removable.
            if let Some(o) = &old {
                let _ = std::fs::rename(o, &self.dest);
            }
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(Error::io(&self.dest, e));
        }
        if let Some(o) = old {
            std::fs::remove_dir_all(&o).map_err(|e| Error::io(&o, e))?;
        }
        Ok(())
    }
}

impl Drop for OutDir {
    /// Without a commit: the temporary folder is removed, and then the
    /// folders [`OutDir::prepare`] created above it, as far as they are
    /// empty.
    fn drop(&mut self) {
        if let Some(tmp) = self.tmp.take() {
            drop(tmp);
            remove_created(&self.parent, self.created.as_deref());
        }
    }
}

/// Remove `dir` and its parents up to and including `top` (the highest
/// folder a run created), stopping at the first that is not empty.
fn remove_created(dir: &Path, top: Option<&Path>) {
    let Some(top) = top else { return };
    if !dir.starts_with(top) {
        return;
    }
    for d in dir.ancestors() {
        if std::fs::remove_dir(d).is_err() || d == top {
            break;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_uncommitted_output_removes_the_folders_it_created() {
        let root = tempfile::tempdir().unwrap();
        let dest = root.path().join("a/b/out");
        let out = OutDir::prepare("--out", &dest, false, &[]).unwrap();
        std::fs::write(out.path().join("x"), b"1").unwrap();
        assert!(root.path().join("a/b").is_dir());
        drop(out);
        let left: Vec<_> = std::fs::read_dir(root.path()).unwrap().collect();
        assert!(left.is_empty(), "{left:?}");
        // A folder that was there before stays, and so does anything that
        // another writer put into a created folder meanwhile.
        std::fs::create_dir(root.path().join("a")).unwrap();
        let out = OutDir::prepare("--out", &dest, false, &[]).unwrap();
        std::fs::write(root.path().join("a/b/other"), b"2").unwrap();
        drop(out);
        assert!(root.path().join("a/b/other").is_file());
        std::fs::remove_file(root.path().join("a/b/other")).unwrap();
        std::fs::remove_dir(root.path().join("a/b")).unwrap();
        let out = OutDir::prepare("--out", &dest, false, &[]).unwrap();
        drop(out);
        assert!(root.path().join("a").is_dir());
        assert!(!root.path().join("a/b").exists());
    }

    #[test]
    fn a_committed_output_keeps_its_folders() {
        let root = tempfile::tempdir().unwrap();
        let dest = root.path().join("a/b/out");
        let out = OutDir::prepare("--out", &dest, false, &[]).unwrap();
        std::fs::write(out.path().join("x"), b"1").unwrap();
        out.commit().unwrap();
        assert_eq!(std::fs::read(dest.join("x")).unwrap(), b"1");
        let names: Vec<_> = std::fs::read_dir(root.path().join("a/b"))
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("out")]);
    }
}
