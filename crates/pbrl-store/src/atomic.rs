//! Write under a temporary name beside the output, rename at the end, clean up on drop.
use crate::{Error, Result};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Temporary outputs not yet committed or dropped, for [`remove_pending_outputs`].
static PENDING: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

/// Removes every temporary output still being written. For a binary's interrupt handler:
/// destructors do not run when a process is killed by a signal.
pub fn remove_pending_outputs() {
    let pending = std::mem::take(&mut *PENDING.lock().unwrap_or_else(|e| e.into_inner()));
    for p in pending {
        remove_any(&p);
    }
}

fn forget(p: &Path) {
    PENDING.lock().unwrap_or_else(|e| e.into_inner()).retain(|q| q != p);
}

/// A temporary output path that is removed unless [`TempOutput::commit`] renames it.
#[derive(Debug)]
pub struct TempOutput {
    tmp: PathBuf,
    dest: PathBuf,
    committed: bool,
}

impl TempOutput {
    /// Reserves `dest`: fails if it exists and `force` is false.
    pub fn new(dest: &Path, force: bool) -> Result<TempOutput> {
        if dest.exists() && !force {
            return Err(Error::OutputExists { path: dest.to_path_buf() });
        }
        let name = dest
            .file_name()
            .ok_or_else(|| Error::format(dest, "output path has no file name"))?
            .to_string_lossy()
            .into_owned();
        let parent = match dest.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        if !parent.is_dir() {
            return Err(Error::format(dest, format!("output directory '{}' does not exist", parent.display())));
        }
        let tmp = parent.join(format!(".{name}.tmp-{}", std::process::id()));
        remove_any(&tmp);
        PENDING.lock().unwrap_or_else(|e| e.into_inner()).push(tmp.clone());
        Ok(TempOutput { tmp, dest: dest.to_path_buf(), committed: false })
    }

    /// The temporary path to write to.
    pub fn path(&self) -> &Path {
        &self.tmp
    }

    /// The final path.
    pub fn dest(&self) -> &Path {
        &self.dest
    }

    /// Moves the temporary output to its final name, replacing what was there.
    pub fn commit(mut self) -> Result<PathBuf> {
        if self.dest.exists() {
            let old = self.tmp.with_extension("old");
            std::fs::rename(&self.dest, &old).map_err(|e| Error::io(&self.dest, e))?;
            remove_any(&old);
        }
        std::fs::rename(&self.tmp, &self.dest).map_err(|e| Error::io(&self.dest, e))?;
        self.committed = true;
        forget(&self.tmp);
        Ok(self.dest.clone())
    }
}

impl Drop for TempOutput {
    fn drop(&mut self) {
        if !self.committed {
            remove_any(&self.tmp);
            forget(&self.tmp);
        }
    }
}

fn remove_any(p: &Path) {
    if p.is_dir() {
        let _ = std::fs::remove_dir_all(p);
    } else {
        let _ = std::fs::remove_file(p);
    }
}
