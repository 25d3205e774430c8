//! Advisory file locks (`flock`-style, via std's `File::lock`) that let two
//! lvrep processes, or two threads, sharing a cache serialise work on one
//! entry: the second waits, then finds the first's finished entry. The lock
//! is released when the guard drops, and by the OS if the process dies, so a
//! killed run never leaves a cache locked. Lock files are never deleted:
//! removing one while another process waits on it would let a third process
//! lock a new file of the same name and run concurrently.

use std::fs::{self, File, TryLockError};
use std::path::{Path, PathBuf};

use super::{Error, Result};

/// An exclusive lock on a lock file, held until dropped.
#[derive(Debug)]
pub struct EntryLock {
    file: File,
    path: PathBuf,
}

impl EntryLock {
    /// Takes the lock, waiting for its holder if there is one.
    pub fn acquire(path: &Path) -> Result<EntryLock> {
        let file = open(path)?;
        match file.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                tracing::info!("waiting for {} (held by another lvrep run)", path.display());
                file.lock().map_err(|e| Error::io(path, e))?;
            }
            Err(TryLockError::Error(e)) => return Err(Error::io(path, e)),
        }
        Ok(EntryLock {
            file,
            path: path.to_path_buf(),
        })
    }

    /// Takes the lock if nobody holds it.
    pub fn try_acquire(path: &Path) -> Result<Option<EntryLock>> {
        let file = open(path)?;
        match file.try_lock() {
            Ok(()) => Ok(Some(EntryLock {
                file,
                path: path.to_path_buf(),
            })),
            Err(TryLockError::WouldBlock) => Ok(None),
            Err(TryLockError::Error(e)) => Err(Error::io(path, e)),
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for EntryLock {
    fn drop(&mut self) {
        // Closing the file releases the lock anyway; unlocking first just
        // makes the release not depend on when the descriptor is closed.
        let _ = self.file.unlock();
    }
}

fn open(path: &Path) -> Result<File> {
    if let Some(dir) = path.parent() {
        fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    File::options()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(path)
        .map_err(|e| Error::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn second_holder_is_refused_until_the_first_drops() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("locks/k.lock");
        let first = EntryLock::acquire(&path).expect("lock");
        assert!(EntryLock::try_acquire(&path).expect("try").is_none());
        drop(first);
        assert!(EntryLock::try_acquire(&path).expect("try").is_some());
    }
}
