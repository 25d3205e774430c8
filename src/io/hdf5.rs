//! HDF5 files, through libhdf5 (`hdf5-metno`): groups and their members,
//! whole datasets read as flat row-major `f32` values or as flags, and string
//! attributes. What the arrays mean is decided one layer up, by
//! `dataset::d4rl` and `dataset::minari`.
//!
//! Every error names the file and, past opening it, the object by its path in
//! the file (key `episode_3/actions`). libhdf5 would print its own error
//! stack to stderr on each failure; that is switched off, so users see only
//! these messages.

use std::io::Read;
use std::path::{Path, PathBuf};

use hdf5::types::{FixedAscii, FixedUnicode, TypeDescriptor, VarLenAscii, VarLenUnicode};

use super::{Error, Result};

/// The HDF5 signature, at byte 0 of a file without a user block.
pub const MAGIC: &[u8] = b"\x89HDF\r\n\x1a\n";

/// The longest fixed-length string attribute read (longer ones are skipped:
/// attributes are optional metadata, not worth a large buffer).
const MAX_FIXED_STRING: usize = 4096;

/// Whether the file starts with the HDF5 signature (cheap: reads 8 bytes).
pub fn has_magic(path: &Path) -> bool {
    std::fs::File::open(path).is_ok_and(|mut f| starts_with_magic(&mut f))
}

fn starts_with_magic(f: &mut std::fs::File) -> bool {
    let mut buf = [0u8; 8];
    f.read_exact(&mut buf).is_ok() && buf == MAGIC
}

/// An HDF5 file open for reading.
#[derive(Debug)]
pub struct File {
    path: PathBuf,
    file: hdf5::File,
}

/// What a group member is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Member {
    Dataset,
    Group,
    /// A committed datatype, or a link that leads nowhere readable.
    Other,
}

impl File {
    /// Opens `path`, checking the signature first so that a file of another
    /// format gets a plain message rather than libhdf5's.
    pub fn open(path: &Path) -> Result<File> {
        // A missing or unreadable file keeps its I/O error kind, which
        // libhdf5 would blur into "unable to open file".
        let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        if !starts_with_magic(&mut f) {
            return Err(Error::invalid(path, "not an HDF5 file (bad signature)"));
        }
        drop(f);
        // hdf5-metno also does this on each thread's first call into
        // libhdf5; said here so the promise does not rest on that detail.
        hdf5::silence_errors(true);
        let file = hdf5::File::open(path).map_err(|e| {
            Error::invalid(
                path,
                format!("not a readable HDF5 file (corrupt or truncated?): {e}"),
            )
        })?;
        Ok(File {
            path: path.to_path_buf(),
            file,
        })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The root group.
    pub fn root(&self) -> Group<'_> {
        Group {
            file: self,
            group: (*self.file).clone(),
            name: String::new(),
        }
    }

    fn err(&self, name: &str, msg: impl std::fmt::Display) -> Error {
        Error::invalid(&self.path, format!("key `{name}`: {msg}"))
    }
}

/// A group of an open file.
#[derive(Debug)]
pub struct Group<'f> {
    file: &'f File,
    group: hdf5::Group,
    /// Path in the file without the leading `/` (empty for the root).
    name: String,
}

impl<'f> Group<'f> {
    /// Path in the file without the leading `/` (empty for the root).
    pub fn name(&self) -> &str {
        &self.name
    }

    fn child_name(&self, member: &str) -> String {
        if self.name.is_empty() {
            member.to_string()
        } else {
            format!("{}/{member}", self.name)
        }
    }

    fn place(&self) -> &str {
        if self.name.is_empty() {
            "/"
        } else {
            &self.name
        }
    }

    fn describe(&self) -> String {
        if self.name.is_empty() {
            "the file".to_string()
        } else {
            format!("`{}`", self.name)
        }
    }

    /// The names of the group's members, in name order.
    pub fn member_names(&self) -> Result<Vec<String>> {
        self.group.member_names().map_err(|e| {
            self.file
                .err(self.place(), format!("cannot list members: {e}"))
        })
    }

    /// What member `name` is, or `None` when there is no such member.
    pub fn member(&self, name: &str) -> Result<Option<Member>> {
        if !self.group.link_exists(name) {
            return Ok(None);
        }
        // A dangling soft or external link exists as a link but has no type.
        Ok(Some(match self.group.loc_type_by_name(name) {
            Ok(hdf5::LocationType::Dataset) => Member::Dataset,
            Ok(hdf5::LocationType::Group) => Member::Group,
            _ => Member::Other,
        }))
    }

    /// The subgroup `name`; an error naming it when it is missing or is not
    /// a group.
    pub fn group(&self, name: &str) -> Result<Group<'f>> {
        let full = self.child_name(name);
        match self.member(name)? {
            Some(Member::Group) => {}
            Some(_) => return Err(self.file.err(&full, "is not a group")),
            None => return Err(self.file.err(&full, "missing")),
        }
        let group = self
            .group
            .group(name)
            .map_err(|e| self.file.err(&full, e))?;
        Ok(Group {
            file: self.file,
            group,
            name: full,
        })
    }

    /// The dataset `name`; an error naming it when it is missing or is not
    /// a dataset.
    pub fn dataset(&self, name: &str) -> Result<Dataset<'f>> {
        match self.optional_dataset(name)? {
            Some(ds) => Ok(ds),
            None => {
                let msg = match self.member_names() {
                    Ok(names) if names.is_empty() => {
                        format!("missing ({} is empty)", self.describe())
                    }
                    Ok(names) => format!("missing ({} has: {})", self.describe(), names.join(", ")),
                    Err(_) => "missing".to_string(),
                };
                Err(self.file.err(&self.child_name(name), msg))
            }
        }
    }

    /// The dataset `name`, or `None` when there is no member of that name;
    /// a member that is not a dataset is an error.
    pub fn optional_dataset(&self, name: &str) -> Result<Option<Dataset<'f>>> {
        let full = self.child_name(name);
        match self.member(name)? {
            Some(Member::Dataset) => {}
            Some(_) => return Err(self.file.err(&full, "is not a dataset")),
            None => return Ok(None),
        }
        let ds = self
            .group
            .dataset(name)
            .map_err(|e| self.file.err(&full, e))?;
        Ok(Some(Dataset {
            file: self.file,
            shape: ds.shape(),
            ds,
            name: full,
        }))
    }

    /// The scalar string attribute `name` (variable- or fixed-length, ASCII
    /// or UTF-8), or `None` when the group has no such attribute or it holds
    /// something else.
    pub fn attr_string(&self, name: &str) -> Result<Option<String>> {
        let exists = self
            .group
            .attr_names()
            .map_err(|e| {
                self.file
                    .err(self.place(), format!("cannot list attributes: {e}"))
            })?
            .iter()
            .any(|a| a == name);
        if !exists {
            return Ok(None);
        }
        let fail = |e: hdf5::Error| {
            self.file
                .err(self.place(), format!("attribute `{name}`: {e}"))
        };
        let attr = self.group.attr(name).map_err(fail)?;
        if !attr.is_scalar() {
            return Ok(None);
        }
        let descriptor = attr.dtype().and_then(|t| t.to_descriptor()).map_err(fail)?;
        let s = match descriptor {
            TypeDescriptor::VarLenUnicode => attr
                .read_scalar::<VarLenUnicode>()
                .map_err(fail)?
                .to_string(),
            TypeDescriptor::VarLenAscii => {
                attr.read_scalar::<VarLenAscii>().map_err(fail)?.to_string()
            }
            // libhdf5 converts between fixed string lengths, padding or
            // cutting; the size check keeps it from cutting.
            TypeDescriptor::FixedAscii(n) if n <= MAX_FIXED_STRING => attr
                .read_scalar::<FixedAscii<MAX_FIXED_STRING>>()
                .map_err(fail)?
                .to_string(),
            TypeDescriptor::FixedUnicode(n) if n <= MAX_FIXED_STRING => attr
                .read_scalar::<FixedUnicode<MAX_FIXED_STRING>>()
                .map_err(fail)?
                .to_string(),
            _ => return Ok(None),
        };
        Ok(Some(s))
    }
}

/// A dataset of an open file.
#[derive(Debug)]
pub struct Dataset<'f> {
    file: &'f File,
    ds: hdf5::Dataset,
    name: String,
    shape: Vec<usize>,
}

impl Dataset<'_> {
    /// Path in the file without the leading `/`.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The dimensions, outermost first (empty for a scalar).
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    /// The number of values (the product of the dimensions).
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The (rows, columns) of a 2-D dataset; any other rank is an error.
    pub fn rows_cols(&self) -> Result<(usize, usize)> {
        match self.shape[..] {
            [rows, cols] => Ok((rows, cols)),
            _ => Err(self.file.err(
                &self.name,
                format!(
                    "expected 2 dimensions (rows × columns), found shape {:?}",
                    self.shape
                ),
            )),
        }
    }

    /// The rows of a column: a 1-D dataset or a 2-D one of one column
    /// (the `(N, 1)` that some writers give scalars); anything else is an
    /// error.
    pub fn column_rows(&self) -> Result<usize> {
        match self.shape[..] {
            [rows] | [rows, 1] => Ok(rows),
            _ => Err(self.file.err(
                &self.name,
                format!(
                    "expected 1 dimension (or rows × 1), found shape {:?}",
                    self.shape
                ),
            )),
        }
    }

    fn descriptor(&self) -> Result<TypeDescriptor> {
        self.ds
            .dtype()
            .and_then(|t| t.to_descriptor())
            .map_err(|e| {
                self.file
                    .err(&self.name, format!("unreadable datatype: {e}"))
            })
    }

    /// All values as `f32`, row-major. Floats and integers of any width are
    /// accepted and converted by libhdf5 while reading, in its small
    /// conversion buffer, so a float64 dataset never exists in memory at
    /// full width. The conversion rounds to nearest and turns values beyond
    /// the `f32` range into infinities, which finiteness checks then see.
    pub fn read_f32(&self) -> Result<Vec<f32>> {
        match self.descriptor()? {
            TypeDescriptor::Float(_) | TypeDescriptor::Integer(_) | TypeDescriptor::Unsigned(_) => {
                self.read_raw()
            }
            other => Err(self
                .file
                .err(&self.name, format!("holds {other}, not numbers"))),
        }
    }

    /// All values as flags: HDF5 booleans (h5py's `bool`, an enum of int8),
    /// or numbers that are each 0 or 1 (anything else is an error naming
    /// its position).
    pub fn read_flags(&self) -> Result<Vec<bool>> {
        match self.descriptor()? {
            TypeDescriptor::Boolean => self.read_raw::<bool>(),
            TypeDescriptor::Float(_) | TypeDescriptor::Integer(_) | TypeDescriptor::Unsigned(_) => {
                // f64 holds every integer up to 2^53 exactly, and a value
                // that large is not a flag however it rounds.
                let values: Vec<f64> = self.read_raw()?;
                let mut flags = Vec::with_capacity(values.len());
                for (i, v) in values.into_iter().enumerate() {
                    if v == 0.0 {
                        flags.push(false);
                    } else if v == 1.0 {
                        flags.push(true);
                    } else {
                        // Whole numbers as integers, others as Rust's short
                        // form (`1e300` rather than 301 digits).
                        let shown = if v.fract() == 0.0 && v.abs() < 1e16 {
                            format!("{}", v as i64)
                        } else {
                            format!("{v:?}")
                        };
                        return Err(self.file.err(
                            &self.name,
                            format!("{}: {shown} is not a flag (0 or 1)", self.position(i)),
                        ));
                    }
                }
                Ok(flags)
            }
            other => Err(self
                .file
                .err(&self.name, format!("holds {other}, not flags"))),
        }
    }

    /// Where flat index `i` lies: `row R` (and `column C` past the first
    /// dimension).
    fn position(&self, i: usize) -> String {
        let inner: usize = self.shape.iter().skip(1).product();
        match inner {
            0 | 1 => format!("row {i}"),
            n => format!("row {}, column {}", i / n, i % n),
        }
    }

    fn read_raw<T: hdf5::H5Type>(&self) -> Result<Vec<T>> {
        self.ds
            .read_raw::<T>()
            .map_err(|e| self.file.err(&self.name, format!("cannot read: {e}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixture(name: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/data/hdf5")
            .join(name)
    }

    fn values() -> File {
        File::open(&fixture("io_values.hdf5")).unwrap()
    }

    fn message(r: Result<impl std::fmt::Debug>) -> String {
        let e = r.unwrap_err();
        assert!(e.is_bad_input(), "{e}");
        e.to_string()
    }

    #[test]
    fn magic_and_open_errors_name_the_file() {
        assert!(has_magic(&fixture("io_values.hdf5")));
        assert!(!has_magic(
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("Cargo.toml")
                .as_path()
        ));
        assert!(!has_magic(&fixture("no-such-file.hdf5")));

        let missing = File::open(&fixture("no-such-file.hdf5")).err().unwrap();
        assert!(
            matches!(&missing, Error::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound)
        );
        let toml = Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.toml");
        let msg = File::open(&toml).err().unwrap().to_string();
        assert!(
            msg.ends_with("Cargo.toml: not an HDF5 file (bad signature)"),
            "{msg}"
        );
        let msg = File::open(&fixture("truncated.hdf5"))
            .err()
            .unwrap()
            .to_string();
        assert!(
            msg.contains("truncated.hdf5: not a readable HDF5 file"),
            "{msg}"
        );
        assert!(msg.contains("truncated file"), "{msg}");
    }

    #[test]
    fn members_and_kinds() {
        let f = values();
        let root = f.root();
        assert_eq!(root.name(), "");
        assert_eq!(root.member("f64").unwrap(), Some(Member::Dataset));
        assert_eq!(root.member("sub").unwrap(), Some(Member::Group));
        assert_eq!(root.member("nothing").unwrap(), None);
        assert!(root.member_names().unwrap().contains(&"cube".to_string()));
        assert_eq!(
            root.optional_dataset("nothing").unwrap().map(|d| d.len()),
            None
        );
        let sub = root.group("sub").unwrap();
        assert_eq!(sub.name(), "sub");
        let msg = message(sub.dataset("x"));
        assert!(
            msg.ends_with("key `sub/x`: missing (`sub` is empty)"),
            "{msg}"
        );
        let msg = message(root.dataset("nothing"));
        assert!(
            msg.contains(
                "key `nothing`: missing (the file has: bad_flags, bools, column, cube, empty,"
            ),
            "{msg}"
        );
        assert!(message(root.dataset("sub")).ends_with("key `sub`: is not a dataset"));
        assert!(message(root.group("f64")).ends_with("key `f64`: is not a group"));
        assert!(message(root.group("nothing")).ends_with("key `nothing`: missing"));
    }

    #[test]
    fn shapes() {
        let f = values();
        let root = f.root();
        let cube = root.dataset("cube").unwrap();
        assert_eq!(cube.shape(), &[2, 2, 2]);
        assert_eq!(cube.len(), 8);
        assert!(message(cube.rows_cols()).ends_with(
            "key `cube`: expected 2 dimensions (rows × columns), found shape [2, 2, 2]"
        ));
        assert!(
            message(cube.column_rows())
                .ends_with("key `cube`: expected 1 dimension (or rows × 1), found shape [2, 2, 2]")
        );
        assert_eq!(root.dataset("i64").unwrap().rows_cols().unwrap(), (2, 2));
        assert_eq!(root.dataset("column").unwrap().column_rows().unwrap(), 4);
        assert_eq!(root.dataset("bools").unwrap().column_rows().unwrap(), 3);
        assert!(message(root.dataset("scalar").unwrap().column_rows()).ends_with("found shape []"));
        let empty = root.dataset("empty").unwrap();
        assert_eq!(empty.rows_cols().unwrap(), (0, 3));
        assert!(empty.is_empty());
        assert_eq!(empty.read_f32().unwrap(), Vec::<f32>::new());
    }

    #[test]
    fn numbers_convert_to_f32_with_overflow_made_infinite() {
        let f = values();
        let root = f.root();
        let v = root.dataset("f64").unwrap().read_f32().unwrap();
        assert_eq!(v[..3], [f32::INFINITY, f32::NEG_INFINITY, f32::INFINITY]);
        assert!(v[3].is_nan());
        // Rounded to nearest, as `as f32` does.
        assert_eq!(v[4], 0.1f64 as f32);
        // Above f32::MAX: infinite, not clamped, so finiteness checks see it.
        assert_eq!(v[5], f32::INFINITY);
        assert_eq!(
            root.dataset("i64").unwrap().read_f32().unwrap(),
            vec![2.0, -5.0, 7.0, 0.0]
        );
        assert_eq!(
            root.dataset("scalar").unwrap().read_f32().unwrap(),
            vec![1.5]
        );
        let msg = message(root.dataset("text").unwrap().read_f32());
        assert!(
            msg.contains("key `text`: holds") && msg.ends_with("not numbers"),
            "{msg}"
        );
    }

    #[test]
    fn flags() {
        let f = values();
        let root = f.root();
        assert_eq!(
            root.dataset("bools").unwrap().read_flags().unwrap(),
            vec![true, false, true]
        );
        assert_eq!(
            root.dataset("u8_flags").unwrap().read_flags().unwrap(),
            vec![false, true, true, false]
        );
        let msg = message(root.dataset("bad_flags").unwrap().read_flags());
        assert!(
            msg.ends_with("key `bad_flags`: row 1, column 1: 3 is not a flag (0 or 1)"),
            "{msg}"
        );
        let msg = message(root.dataset("f64").unwrap().read_flags());
        assert!(
            msg.ends_with("key `f64`: row 0: 1e300 is not a flag (0 or 1)"),
            "{msg}"
        );
        assert!(message(root.dataset("text").unwrap().read_flags()).ends_with("not flags"));
    }

    #[test]
    fn string_attributes() {
        let f = values();
        let root = f.root();
        assert_eq!(
            root.attr_string("varlen").unwrap().as_deref(),
            Some("h\u{e9}llo")
        );
        assert_eq!(
            root.attr_string("fixed").unwrap().as_deref(),
            Some("fixed-ascii")
        );
        assert_eq!(root.attr_string("number").unwrap(), None);
        assert_eq!(root.attr_string("strings").unwrap(), None);
        assert_eq!(root.attr_string("absent").unwrap(), None);
    }
}
