//! Files, the one place the crate touches them: bounded reads and safe,
//! atomic writes.
//!
//! Reads: the file type and size come from metadata first. Only regular
//! files are read (a FIFO, a device such as `/dev/zero`, a directory or a
//! socket is refused by name before a byte is read), through a reader
//! bounded at `limit + 1` bytes, so a file that grows while being read is
//! refused too.
//!
//! Writes: the bytes go to a temporary file created exclusively
//! (`O_EXCL`, unpredictable name, by the `tempfile` crate) in the
//! destination's folder, are synced, and the file is renamed over the
//! destination. A rename replaces a symlink itself, never its target, so a
//! planted link cannot redirect the write. A destination that exists and is
//! not a regular file (a device, a FIFO, a directory, a symlink) is refused.
//! No half-written output is ever left at the destination. An output
//! written in pieces (a dump streamed while a run goes) uses the same path
//! through [`AtomicFile`]; its scratch data lives in an anonymous file of
//! the destination's folder ([`scratch_file_for`]).

use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use crate::base::limits::Limits;
use crate::{Error, Result};

/// What a path is, from `symlink_metadata` (a symlink is not followed).
pub(crate) fn kind_name(ft: &std::fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if ft.is_fifo() {
            return "a FIFO";
        }
        if ft.is_char_device() {
            return "a character device";
        }
        if ft.is_block_device() {
            return "a block device";
        }
        if ft.is_socket() {
            return "a socket";
        }
    }
    if ft.is_dir() {
        "a directory"
    } else if ft.is_symlink() {
        "a symbolic link"
    } else if ft.is_file() {
        "a regular file"
    } else {
        "not a regular file"
    }
}

/// Read a whole regular file, refusing it over the global
/// `max_file_bytes` limit.
pub fn read_file_bounded(path: &Path) -> Result<Vec<u8>> {
    read_file_bounded_by(path, Limits::global().max_file_bytes)
}

/// Read a whole regular file, refusing files over `limit` bytes (checked
/// from the metadata before reading and again while reading) and anything
/// that is not a regular file (after following symlinks).
pub fn read_file_bounded_by(path: &Path, limit: u64) -> Result<Vec<u8>> {
    let (f, len) = open_regular_bounded(path, limit)?;
    let too_big = |got: u64| Error::Limit {
        what: format!("file size of {}", path.display()),
        limit,
        got,
    };
    let mut buf = Vec::with_capacity(len as usize);
    f.take(limit.saturating_add(1))
        .read_to_end(&mut buf)
        .map_err(|e| Error::io(path, e))?;
    if buf.len() as u64 > limit {
        return Err(too_big(buf.len() as u64));
    }
    Ok(buf)
}

/// Open a regular file (after following symlinks) of at most `limit`
/// bytes, both checked from its metadata before anything is read; returns
/// the file and its size. Anything else (a directory, a FIFO, a device) is
/// refused naming what it is.
pub fn open_regular_bounded(path: &Path, limit: u64) -> Result<(std::fs::File, u64)> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if !meta.file_type().is_file() {
        return Err(Error::invalid(
            "input file",
            format!(
                "{} is {}, not a regular file",
                path.display(),
                kind_name(&meta.file_type())
            ),
        ));
    }
    if meta.len() > limit {
        return Err(Error::Limit {
            what: format!("file size of {}", path.display()),
            limit,
            got: meta.len(),
        });
    }
    let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    Ok((f, meta.len()))
}

/// [`read_file_bounded_by`] decoded as UTF-8 text (an error names the file).
pub fn read_text_bounded_by(path: &Path, limit: u64) -> Result<String> {
    let bytes = read_file_bounded_by(path, limit)?;
    String::from_utf8(bytes)
        .map_err(|_| Error::format(path.display().to_string(), "not UTF-8 text"))
}

/// [`read_text_bounded_by`] with the global `max_file_bytes` limit.
pub fn read_text(path: &Path) -> Result<String> {
    read_text_bounded_by(path, Limits::global().max_file_bytes)
}

/// A JSON or JSON-lines file as text, bounded by the global
/// `max_json_bytes` (a parsed JSON value, or CSV rows as strings, take up to
/// ~16-20x their text).
pub fn read_json_text(path: &Path) -> Result<String> {
    read_text_bounded_by(path, Limits::global().max_json_bytes)
}

/// FNV-1a 64 of a file's bytes (read bounded by the global
/// `max_file_bytes`), as 16 hex digits: what a run's dump records as
/// `mesh_fnv1a64` for its OBJ.
pub fn file_fnv1a64_hex(path: &Path) -> Result<String> {
    let b = read_file_bounded_by(path, Limits::global().max_file_bytes)?;
    Ok(format!("{:016x}", crate::base::rng::fnv1a64(&b)))
}

/// The folder a path's file lives in (`.` for a bare file name).
fn parent_dir(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Refuse a destination that exists and is not a regular file. A missing
/// destination is fine.
pub fn check_output_target(path: &Path) -> Result<()> {
    if path.file_name().is_none() {
        return Err(Error::invalid(
            "output path",
            format!("{} has no file name", path.display()),
        ));
    }
    match std::fs::symlink_metadata(path) {
        Ok(m) if m.file_type().is_file() => Ok(()),
        Ok(m) => Err(Error::invalid(
            "output path",
            format!(
                "{} is {}: refusing to replace it (outputs replace regular files only)",
                path.display(),
                kind_name(&m.file_type())
            ),
        )),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(Error::io(path, e)),
    }
}

/// Write `bytes` to `path` atomically and safely (see the module docs): an
/// exclusive temporary file in the same folder, synced, then renamed over
/// `path`. Refuses a `path` that exists and is not a regular file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let mut f = AtomicFile::create(path)?;
    f.write_all(bytes)?;
    f.commit()
}

/// An output file written in pieces and put in place atomically: the
/// streaming form of [`write_atomic`], with the same rules (an exclusive
/// temporary file with an unpredictable name in the destination's folder,
/// synced and renamed over the destination by [`AtomicFile::commit`]; a
/// destination that is not a regular file refused, at creation and again
/// just before the rename). Dropped without a commit, the temporary file is
/// removed and the destination is untouched.
pub struct AtomicFile {
    path: PathBuf,
    tmp: tempfile::NamedTempFile,
}

impl AtomicFile {
    /// Start writing `path` (see the type's docs).
    pub fn create(path: &Path) -> Result<Self> {
        check_output_target(path)?;
        let dir = parent_dir(path);
        let name = path.file_name().unwrap_or_default().to_string_lossy();
        // A replaced file keeps its permissions; a new one gets rw-r--r--
        // (the temporary file itself is created 0600 until then).
        let perms = std::fs::metadata(path).ok().map(|m| m.permissions());
        let tmp = tempfile::Builder::new()
            .prefix(&format!(".{name}."))
            .suffix(".tmp")
            .tempfile_in(&dir)
            .map_err(|e| Error::io(&dir, e))?;
        if let Some(perms) = perms.or_else(default_permissions) {
            tmp.as_file()
                .set_permissions(perms)
                .map_err(|e| Error::io(path, e))?;
        }
        Ok(AtomicFile {
            path: path.to_path_buf(),
            tmp,
        })
    }

    /// Append `bytes`.
    pub fn write_all(&mut self, bytes: &[u8]) -> Result<()> {
        self.tmp
            .write_all(bytes)
            .map_err(|e| Error::io(&self.path, e))
    }

    /// Append everything `r` yields (a bounded copy buffer, never the whole
    /// stream in memory).
    pub fn copy_from(&mut self, r: &mut impl Read) -> Result<u64> {
        std::io::copy(r, &mut self.tmp).map_err(|e| Error::io(&self.path, e))
    }

    /// Sync the temporary file and rename it over the destination.
    pub fn commit(self) -> Result<()> {
        let path = self.path;
        self.tmp
            .as_file()
            .sync_all()
            .map_err(|e| Error::io(&path, e))?;
        // Checked again just before the rename: the window is the writes.
        check_output_target(&path)?;
        self.tmp
            .persist(&path)
            .map_err(|e| Error::io(&path, e.error))?;
        Ok(())
    }
}

/// An anonymous scratch file in the folder of the output `path` (same file
/// system as the output, never a RAM-backed `/tmp`): on Linux it has no name
/// at all (`O_TMPFILE`), elsewhere it is created exclusively and unlinked at
/// once, so nothing is left behind even when the process is killed.
pub fn scratch_file_for(path: &Path) -> Result<std::fs::File> {
    let dir = parent_dir(path);
    tempfile::tempfile_in(&dir).map_err(|e| Error::io(&dir, e))
}

/// Permissions of a new output: rw-r--r-- on Unix (elsewhere the
/// platform's default).
fn default_permissions() -> Option<std::fs::Permissions> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        Some(std::fs::Permissions::from_mode(0o644))
    }
    #[cfg(not(unix))]
    {
        None
    }
}

/// Write several files, each as [`write_atomic`], after checking that every
/// destination folder exists and no destination is refused: an output that
/// cannot be written is found before any other is written.
pub fn write_files_atomic(files: &[(PathBuf, Vec<u8>)]) -> Result<()> {
    for (p, _) in files {
        check_output_target(p)?;
        let dir = parent_dir(p);
        if !dir.is_dir() {
            return Err(Error::io(
                p,
                std::io::Error::new(
                    std::io::ErrorKind::NotFound,
                    format!("folder {} does not exist", dir.display()),
                ),
            ));
        }
    }
    for (p, b) in files {
        write_atomic(p, b)?;
    }
    Ok(())
}

/// True when `a` and `b` name the same existing file (same device and
/// inode on Unix; equal canonical paths elsewhere).
pub fn same_file(a: &Path, b: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        match (std::fs::metadata(a), std::fs::metadata(b)) {
            (Ok(x), Ok(y)) => x.dev() == y.dev() && x.ino() == y.ino(),
            _ => false,
        }
    }
    #[cfg(not(unix))]
    {
        match (a.canonicalize(), b.canonicalize()) {
            (Ok(x), Ok(y)) => x == y,
            _ => false,
        }
    }
}

/// Check a command's outputs before the first byte is written: no output
/// given twice, none the same file as an input, and none that exists unless
/// `force` (and then only a regular file). `outputs` and `inputs` are
/// `(option name, path)` pairs.
pub fn check_outputs(
    outputs: &[(&str, &Path)],
    inputs: &[(&str, &Path)],
    force: bool,
) -> Result<()> {
    for (i, (oa, pa)) in outputs.iter().enumerate() {
        for (ob, pb) in &outputs[..i] {
            if pa == pb
                || same_file(pa, pb)
                || (parent_dir(pa) == parent_dir(pb) && pa.file_name() == pb.file_name())
            {
                return Err(Error::invalid(
                    "outputs",
                    format!("{ob} and {oa} name the same file {}", pa.display()),
                ));
            }
        }
        for (ib, pb) in inputs {
            if same_file(pa, pb) {
                return Err(Error::invalid(
                    "outputs",
                    format!(
                        "{oa} {} is the input {ib}: refusing to overwrite an input",
                        pa.display()
                    ),
                ));
            }
        }
        check_output_target(pa)?;
        if !force && std::fs::symlink_metadata(pa).is_ok() {
            return Err(Error::invalid(
                "output path",
                format!("{oa} {} exists (use --force to replace it)", pa.display()),
            ));
        }
    }
    Ok(())
}

/// Check a name from a command line or a file that becomes one path
/// component (a class, a model or mesh id): not empty, no `/` or `\\`, not
/// `.` or `..`, no NUL. `what` names it in the error.
pub fn check_name(what: &str, name: &str) -> Result<()> {
    let bad = |why: &str| Error::invalid(what, format!("{name:?}: {why}"));
    if name.is_empty() {
        return Err(bad("empty name"));
    }
    if name.contains(['/', '\\', '\0']) {
        return Err(bad("a name may not hold a path separator"));
    }
    if name == "." || name == ".." {
        return Err(bad("a name may not be '.' or '..'"));
    }
    Ok(())
}

/// Check a relative path from a file (a dataset's image, mask or model
/// path, resolved under the dataset root): not empty, not absolute, no `..`
/// component, no NUL, so it stays under the root.
pub fn check_relative_path(what: &str, path: &str) -> Result<()> {
    let bad = |why: &str| Error::invalid(what, format!("{path:?}: {why}"));
    if path.is_empty() {
        return Err(bad("empty path"));
    }
    if path.contains('\0') {
        return Err(bad("NUL in a path"));
    }
    let p = Path::new(path);
    if p.is_absolute() || path.starts_with(['/', '\\']) {
        return Err(bad(
            "an absolute path (must be relative to the dataset root)",
        ));
    }
    if p.components().any(|c| {
        !matches!(
            c,
            std::path::Component::Normal(_) | std::path::Component::CurDir
        )
    }) || path.split(['/', '\\']).any(|c| c == "..")
    {
        return Err(bad(
            "'..' or a root component: the path would leave the dataset root",
        ));
    }
    Ok(())
}

/// Refuse an input path that is not a regular file (after following
/// symlinks), naming `flag`: a directory, a FIFO or a device such as
/// `/dev/zero` is reported as what it is, a missing file as missing.
pub fn check_input_file(flag: &str, path: &Path) -> Result<()> {
    match std::fs::metadata(path) {
        Ok(m) if m.file_type().is_file() => Ok(()),
        Ok(m) => Err(Error::invalid(
            flag,
            format!(
                "{} is {}, not a regular file",
                path.display(),
                kind_name(&m.file_type())
            ),
        )),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Err(Error::Missing {
            what: format!("{flag} file {}", path.display()),
        }),
        Err(e) => Err(Error::io(path, e)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn write_replaces_regular_files_only() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("a.bin");
        write_atomic(&p, b"one").unwrap();
        write_atomic(&p, b"two").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"two");
        let sub = d.path().join("sub");
        std::fs::create_dir(&sub).unwrap();
        assert!(write_atomic(&sub, b"x").is_err());
        // Nothing else left in the folder.
        let names: Vec<_> = std::fs::read_dir(d.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 2, "{names:?}");
    }

    #[cfg(unix)]
    #[test]
    fn new_files_are_world_readable_and_replaced_ones_keep_their_mode() {
        use std::os::unix::fs::PermissionsExt;
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("new.bin");
        write_atomic(&p, b"x").unwrap();
        assert_eq!(
            std::fs::metadata(&p).unwrap().permissions().mode() & 0o777,
            0o644
        );
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).unwrap();
        write_atomic(&p, b"y").unwrap();
        assert_eq!(
            std::fs::metadata(&p).unwrap().permissions().mode() & 0o777,
            0o600
        );
    }

    #[cfg(unix)]
    #[test]
    fn symlink_destination_is_refused_and_target_untouched() {
        let d = tempfile::tempdir().unwrap();
        let victim = d.path().join("victim");
        std::fs::write(&victim, b"keep").unwrap();
        let link = d.path().join("out.png");
        std::os::unix::fs::symlink(&victim, &link).unwrap();
        let e = write_atomic(&link, b"evil").unwrap_err();
        assert!(e.to_string().contains("symbolic link"), "{e}");
        assert_eq!(std::fs::read(&victim).unwrap(), b"keep");
    }

    #[test]
    fn names_and_relative_paths() {
        for ok in ["chair", "IKEA_MALM_2", "a.b", "x-y"] {
            check_name("n", ok).unwrap();
        }
        for bad in ["", ".", "..", "a/b", "../x", "a\\b", "/abs"] {
            let e = check_name("--mesh NAME", bad).unwrap_err().to_string();
            assert!(e.contains("--mesh NAME"), "{e}");
        }
        for ok in ["img/bed/0001.png", "model/chair/x/model.obj", "./a.png"] {
            check_relative_path("p", ok).unwrap();
        }
        for bad in ["", "/etc/passwd", "../x", "img/../../x", "a\\..\\b"] {
            assert!(check_relative_path("p", bad).is_err(), "{bad}");
        }
    }

    #[cfg(unix)]
    #[test]
    fn devices_and_fifos_are_not_read() {
        let e = read_file_bounded_by(Path::new("/dev/zero"), 1 << 20).unwrap_err();
        assert!(e.to_string().contains("character device"), "{e}");
        let e = read_file_bounded_by(Path::new("/"), 1 << 20).unwrap_err();
        assert!(e.to_string().contains("directory"), "{e}");
    }
}
