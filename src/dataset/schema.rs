//! The transition dataset of DESIGN.md 1.1: its Arrow schema, the
//! `lvrep.dataset` metadata, and [`Transitions`], the columnar in-memory form
//! every reader produces and the Parquet writer consumes.

use std::collections::BTreeMap;
use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Int64Array, RecordBatch,
    UInt32Array,
};
use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Parquet key-value metadata key holding [`DatasetMeta`] as JSON.
pub const METADATA_KEY: &str = "lvrep.dataset";

/// The Arrow schema of a dataset with these dimensions.
pub fn arrow_schema(obs_dim: usize, act_dim: usize) -> Schema {
    Schema::new(vec![
        Field::new("episode", DataType::UInt32, false),
        Field::new("step", DataType::UInt32, false),
        Field::new("obs", vector_type(obs_dim), false),
        Field::new("action", vector_type(act_dim), false),
        Field::new("reward", DataType::Float32, false),
        Field::new("next_obs", vector_type(obs_dim), false),
        Field::new("terminated", DataType::Boolean, false),
        Field::new("truncated", DataType::Boolean, false),
        Field::new("timestamp_ns", DataType::Int64, true),
    ])
}

fn item_field() -> Arc<Field> {
    Arc::new(Field::new("item", DataType::Float32, false))
}

fn vector_type(dim: usize) -> DataType {
    DataType::FixedSizeList(item_field(), dim as i32)
}

/// One input file a dataset was made from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Source {
    /// As given on the command line (informational: never part of a key).
    pub path: String,
    pub sha256: String,
    pub format: String,
}

/// The `lvrep.dataset` metadata JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetMeta {
    pub obs_dim: usize,
    pub act_dim: usize,
    pub env: Option<String>,
    pub source: Vec<Source>,
    pub episodes: u64,
    pub transitions: u64,
    pub lvrep_version: String,
}

/// Steps left out of a dataset, counted by reason (`gap_exceeded`,
/// `missing_obs`, `missing_action`, `missing_reward`, `no_next_obs`,
/// `nonfinite`).
pub type DropCounts = BTreeMap<String, u64>;

/// Adds `from` into `into`.
pub fn merge_drops(into: &mut DropCounts, from: &DropCounts) {
    for (k, v) in from {
        *into.entry(k.clone()).or_default() += v;
    }
}

/// One transition, borrowed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row<'a> {
    pub episode: u32,
    pub step: u32,
    pub obs: &'a [f32],
    pub action: &'a [f32],
    pub reward: f32,
    pub next_obs: &'a [f32],
    pub terminated: bool,
    pub truncated: bool,
    pub timestamp_ns: Option<i64>,
}

impl Row<'_> {
    /// The first field holding a NaN or infinity, if any.
    pub fn nonfinite_field(&self) -> Option<&'static str> {
        let bad = |v: &[f32]| v.iter().any(|x| !x.is_finite());
        if bad(self.obs) {
            Some("obs")
        } else if bad(self.action) {
            Some("action")
        } else if !self.reward.is_finite() {
            Some("reward")
        } else if bad(self.next_obs) {
            Some("next_obs")
        } else {
            None
        }
    }
}

/// Transitions in columns; vectors are stored flat, row-major.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Transitions {
    pub obs_dim: usize,
    pub act_dim: usize,
    pub episode: Vec<u32>,
    pub step: Vec<u32>,
    pub obs: Vec<f32>,
    pub action: Vec<f32>,
    pub reward: Vec<f32>,
    pub next_obs: Vec<f32>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    pub timestamp_ns: Vec<Option<i64>>,
}

/// Dense episode numbers for sorted rows that arrive in pieces: each run
/// of equal source episode numbers becomes the next number from 0, and so
/// does the first run of every input ([`Episodes::next_input`]), whatever
/// its source number.
#[derive(Debug, Default)]
pub struct Episodes {
    current: Option<u32>,
    source: Option<u32>,
}

impl Episodes {
    /// The rows after this are another input's: their episodes are new.
    pub fn next_input(&mut self) {
        self.source = None;
    }

    /// Renumbers `t`'s episodes (its rows follow the ones renumbered before).
    pub fn renumber(&mut self, t: &mut Transitions) {
        let (mut current, mut source) = (self.current, self.source);
        for e in &mut t.episode {
            let dense = match current {
                Some(c) if source == Some(*e) => c,
                Some(c) => c + 1,
                None => 0,
            };
            (current, source) = (Some(dense), Some(*e));
            *e = dense;
        }
        (self.current, self.source) = (current, source);
    }

    /// Episodes numbered so far.
    pub fn count(&self) -> u64 {
        self.current.map_or(0, |c| u64::from(c) + 1)
    }
}

/// Rows `perm` of a column of `dim` values a row, in that order (in
/// parallel: the copy is memory-bound and a dataset may be large).
fn gather<T: Copy + Default + Send + Sync>(src: &[T], dim: usize, perm: &[usize]) -> Vec<T> {
    let mut out = vec![T::default(); perm.len() * dim];
    if dim > 0 {
        out.par_chunks_mut(dim)
            .zip(perm.par_iter())
            .for_each(|(row, &i)| row.copy_from_slice(&src[i * dim..(i + 1) * dim]));
    }
    out
}

impl Transitions {
    pub fn new(obs_dim: usize, act_dim: usize) -> Self {
        Transitions {
            obs_dim,
            act_dim,
            ..Default::default()
        }
    }

    pub fn with_capacity(obs_dim: usize, act_dim: usize, n: usize) -> Self {
        Transitions {
            obs_dim,
            act_dim,
            episode: Vec::with_capacity(n),
            step: Vec::with_capacity(n),
            obs: Vec::with_capacity(n * obs_dim),
            action: Vec::with_capacity(n * act_dim),
            reward: Vec::with_capacity(n),
            next_obs: Vec::with_capacity(n * obs_dim),
            terminated: Vec::with_capacity(n),
            truncated: Vec::with_capacity(n),
            timestamp_ns: Vec::with_capacity(n),
        }
    }

    pub fn len(&self) -> usize {
        self.episode.len()
    }

    /// Room for at least `rows` rows in all, each column grown once (to
    /// exactly that) if it has less.
    pub fn reserve_rows(&mut self, rows: usize) {
        let n = rows.saturating_sub(self.len());
        let (o, a) = (self.obs_dim, self.act_dim);
        self.episode.reserve_exact(n);
        self.step.reserve_exact(n);
        self.obs.reserve_exact(n * o);
        self.action.reserve_exact(n * a);
        self.reward.reserve_exact(n);
        self.next_obs.reserve_exact(n * o);
        self.terminated.reserve_exact(n);
        self.truncated.reserve_exact(n);
        self.timestamp_ns.reserve_exact(n);
    }

    pub fn is_empty(&self) -> bool {
        self.episode.is_empty()
    }

    /// Appends a row. The caller has checked the vector lengths (a mismatch
    /// is a bug, so this panics rather than corrupting the columns).
    pub fn push(&mut self, r: &Row<'_>) {
        assert!(
            r.obs.len() == self.obs_dim
                && r.next_obs.len() == self.obs_dim
                && r.action.len() == self.act_dim,
            "row dimensions do not match the dataset"
        );
        self.episode.push(r.episode);
        self.step.push(r.step);
        self.obs.extend_from_slice(r.obs);
        self.action.extend_from_slice(r.action);
        self.reward.push(r.reward);
        self.next_obs.extend_from_slice(r.next_obs);
        self.terminated.push(r.terminated);
        self.truncated.push(r.truncated);
        self.timestamp_ns.push(r.timestamp_ns);
    }

    pub fn row(&self, i: usize) -> Row<'_> {
        let (o, a) = (self.obs_dim, self.act_dim);
        Row {
            episode: self.episode[i],
            step: self.step[i],
            obs: &self.obs[i * o..(i + 1) * o],
            action: &self.action[i * a..(i + 1) * a],
            reward: self.reward[i],
            next_obs: &self.next_obs[i * o..(i + 1) * o],
            terminated: self.terminated[i],
            truncated: self.truncated[i],
            timestamp_ns: self.timestamp_ns[i],
        }
    }

    /// Appends all rows of `other` (same dimensions), adding `episode_offset`
    /// to its episode numbers.
    pub fn append(&mut self, other: &Transitions, episode_offset: u32) {
        assert_eq!((self.obs_dim, self.act_dim), (other.obs_dim, other.act_dim));
        self.episode
            .extend(other.episode.iter().map(|e| e + episode_offset));
        self.step.extend_from_slice(&other.step);
        self.obs.extend_from_slice(&other.obs);
        self.action.extend_from_slice(&other.action);
        self.reward.extend_from_slice(&other.reward);
        self.next_obs.extend_from_slice(&other.next_obs);
        self.terminated.extend_from_slice(&other.terminated);
        self.truncated.extend_from_slice(&other.truncated);
        self.timestamp_ns.extend_from_slice(&other.timestamp_ns);
    }

    /// The rows in the order `perm` gives.
    pub fn permuted(&self, perm: &[usize]) -> Transitions {
        Transitions {
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            episode: gather(&self.episode, 1, perm),
            step: gather(&self.step, 1, perm),
            obs: gather(&self.obs, self.obs_dim, perm),
            action: gather(&self.action, self.act_dim, perm),
            reward: gather(&self.reward, 1, perm),
            next_obs: gather(&self.next_obs, self.obs_dim, perm),
            terminated: gather(&self.terminated, 1, perm),
            truncated: gather(&self.truncated, 1, perm),
            timestamp_ns: gather(&self.timestamp_ns, 1, perm),
        }
    }

    /// Number of distinct episodes (rows of one episode are contiguous).
    pub fn episode_count(&self) -> u64 {
        let mut n = 0;
        let mut last = None;
        for &e in &self.episode {
            if last != Some(e) {
                n += 1;
                last = Some(e);
            }
        }
        n
    }

    /// The normal form every dataset is written in: rows sorted by the source
    /// (episode, step), episodes renumbered densely from 0 in that order, and
    /// the last row of each episode flagged: when it is neither terminated
    /// nor truncated (its episode's true end was dropped, or the log ended),
    /// it becomes truncated, since the dataset's episode ends there.
    pub fn normalise(self) -> Transitions {
        let mut t = self.sorted();
        Episodes::default().renumber(&mut t);
        t.flag_episode_ends(None);
        t
    }

    /// The rows sorted by (episode, step), rows of equal keys in their order.
    pub fn sorted(self) -> Transitions {
        // (episode, step, row) is unique, so the unstable sort orders rows
        // of equal (episode, step) by their position, as a stable sort would.
        let mut keys: Vec<(u64, usize)> = (0..self.len())
            .map(|i| {
                (
                    (u64::from(self.episode[i]) << 32) | u64::from(self.step[i]),
                    i,
                )
            })
            .collect();
        keys.par_sort_unstable();
        let perm: Vec<usize> = keys.into_iter().map(|(_, i)| i).collect();
        if perm.windows(2).all(|w| w[0] < w[1]) {
            self
        } else {
            self.permuted(&perm)
        }
    }

    /// Flags the last row of each episode that is neither terminated nor
    /// truncated as truncated; `next` is the episode of the row after the
    /// last one (`None`: the dataset ends there).
    pub fn flag_episode_ends(&mut self, next: Option<u32>) {
        let n = self.len();
        for i in 0..n {
            let after = if i + 1 < n {
                Some(self.episode[i + 1])
            } else {
                next
            };
            if after != Some(self.episode[i]) && !self.terminated[i] {
                self.truncated[i] = true;
            }
        }
    }

    /// Moves rows `at..` into a new dataset (a copy of those rows only).
    pub fn split_off(&mut self, at: usize) -> Transitions {
        let (o, a) = (self.obs_dim, self.act_dim);
        Transitions {
            obs_dim: o,
            act_dim: a,
            episode: self.episode.split_off(at),
            step: self.step.split_off(at),
            obs: self.obs.split_off(at * o),
            action: self.action.split_off(at * a),
            reward: self.reward.split_off(at),
            next_obs: self.next_obs.split_off(at * o),
            terminated: self.terminated.split_off(at),
            truncated: self.truncated.split_off(at),
            timestamp_ns: self.timestamp_ns.split_off(at),
        }
    }

    /// The Arrow record batch of rows `start..end` (a copy).
    pub fn to_record_batch(
        &self,
        start: usize,
        end: usize,
    ) -> Result<RecordBatch, arrow::error::ArrowError> {
        let (o, a) = (self.obs_dim, self.act_dim);
        Transitions {
            obs_dim: o,
            act_dim: a,
            episode: self.episode[start..end].to_vec(),
            step: self.step[start..end].to_vec(),
            obs: self.obs[start * o..end * o].to_vec(),
            action: self.action[start * a..end * a].to_vec(),
            reward: self.reward[start..end].to_vec(),
            next_obs: self.next_obs[start * o..end * o].to_vec(),
            terminated: self.terminated[start..end].to_vec(),
            truncated: self.truncated[start..end].to_vec(),
            timestamp_ns: self.timestamp_ns[start..end].to_vec(),
        }
        .into_record_batch()
    }

    /// The whole dataset as one Arrow record batch, its columns taking
    /// over the vectors' memory (no copy; slices of it are free too).
    pub fn into_record_batch(self) -> Result<RecordBatch, arrow::error::ArrowError> {
        let schema: SchemaRef = Arc::new(arrow_schema(self.obs_dim, self.act_dim));
        let vec_col = |v: Vec<f32>, dim: usize| -> Result<ArrayRef, arrow::error::ArrowError> {
            Ok(Arc::new(FixedSizeListArray::try_new(
                item_field(),
                dim as i32,
                Arc::new(Float32Array::from(v)),
                None,
            )?))
        };
        let columns: Vec<ArrayRef> = vec![
            Arc::new(UInt32Array::from(self.episode)),
            Arc::new(UInt32Array::from(self.step)),
            vec_col(self.obs, self.obs_dim)?,
            vec_col(self.action, self.act_dim)?,
            Arc::new(Float32Array::from(self.reward)),
            vec_col(self.next_obs, self.obs_dim)?,
            Arc::new(BooleanArray::from(self.terminated)),
            Arc::new(BooleanArray::from(self.truncated)),
            Arc::new(Int64Array::from(self.timestamp_ns)),
        ];
        RecordBatch::try_new(schema, columns)
    }

    /// Appends the rows of a record batch in the dataset schema. Columns
    /// are found by name, in any order. A vector column's list items may
    /// have any name (pyarrow writes `element`, arrow-rs `item`) and may be
    /// declared nullable, so long as no value is null; `timestamp_ns` may
    /// be left out (all null).
    pub fn extend_from_batch(&mut self, batch: &RecordBatch) -> Result<(), String> {
        let expected = arrow_schema(self.obs_dim, self.act_dim);
        let schema = batch.schema();
        if let Some(f) = schema
            .fields()
            .iter()
            .find(|f| expected.field_with_name(f.name()).is_err())
        {
            let names: Vec<&str> = expected
                .fields()
                .iter()
                .map(|f| f.name().as_str())
                .collect();
            return Err(format!(
                "column `{}` is not in the lvrep transition schema ({})",
                f.name(),
                names.join(", ")
            ));
        }
        let n = batch.num_rows();
        let mut cols: Vec<ArrayRef> = Vec::with_capacity(expected.fields().len());
        for want in expected.fields() {
            let Ok(i) = schema.index_of(want.name()) else {
                if want.is_nullable() {
                    cols.push(arrow::array::new_null_array(want.data_type(), n));
                    continue;
                }
                return Err(format!("column `{}` is missing", want.name()));
            };
            let (got, col) = (schema.field(i), batch.column(i));
            if !same_type(got.data_type(), want.data_type()) {
                return Err(format!(
                    "column `{}` is {}, not {} (obs_dim {}, act_dim {})",
                    want.name(),
                    got.data_type(),
                    want.data_type(),
                    self.obs_dim,
                    self.act_dim
                ));
            }
            let item_nulls = col
                .as_any()
                .downcast_ref::<FixedSizeListArray>()
                .map_or(0, |l| l.values().null_count());
            if !want.is_nullable() && col.null_count() + item_nulls > 0 {
                return Err(format!("column `{}` has nulls", want.name()));
            }
            cols.push(col.clone());
        }
        fn col<T: 'static>(cols: &[ArrayRef], i: usize) -> &T {
            cols[i]
                .as_any()
                .downcast_ref::<T>()
                .expect("type checked against the schema")
        }
        fn floats(cols: &[ArrayRef], i: usize, out: &mut Vec<f32>) {
            let list = col::<FixedSizeListArray>(cols, i);
            let values = list
                .values()
                .as_any()
                .downcast_ref::<Float32Array>()
                .expect("checked");
            let dim = list.value_length() as usize;
            let off = list.offset() * dim;
            out.extend_from_slice(&values.values()[off..off + list.len() * dim]);
        }
        self.episode
            .extend(col::<UInt32Array>(&cols, 0).values().iter());
        self.step
            .extend(col::<UInt32Array>(&cols, 1).values().iter());
        floats(&cols, 2, &mut self.obs);
        floats(&cols, 3, &mut self.action);
        self.reward
            .extend(col::<Float32Array>(&cols, 4).values().iter());
        floats(&cols, 5, &mut self.next_obs);
        self.terminated.extend(
            col::<BooleanArray>(&cols, 6)
                .iter()
                .map(|b| b.unwrap_or(false)),
        );
        self.truncated.extend(
            col::<BooleanArray>(&cols, 7)
                .iter()
                .map(|b| b.unwrap_or(false)),
        );
        self.timestamp_ns.extend(col::<Int64Array>(&cols, 8).iter());
        Ok(())
    }
}

/// Equal Arrow types, but for the name and nullability of a list's item
/// field (the values' nulls are checked separately).
fn same_type(got: &DataType, want: &DataType) -> bool {
    match (got, want) {
        (DataType::FixedSizeList(g, n), DataType::FixedSizeList(w, m)) => {
            n == m && g.data_type() == w.data_type()
        }
        _ => got == want,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(episode: u32, step: u32, x: f32, terminated: bool) -> (u32, u32, [f32; 2], bool) {
        (episode, step, [x, x + 1.0], terminated)
    }

    fn build(rows: &[(u32, u32, [f32; 2], bool)]) -> Transitions {
        let mut t = Transitions::new(2, 1);
        for (e, s, o, term) in rows {
            t.push(&Row {
                episode: *e,
                step: *s,
                obs: o,
                action: &[o[0]],
                reward: o[0],
                next_obs: o,
                terminated: *term,
                truncated: false,
                timestamp_ns: None,
            });
        }
        t
    }

    #[test]
    fn normalise_sorts_renumbers_and_flags_episode_ends() {
        let t = build(&[
            row(9, 1, 3.0, true),
            row(4, 2, 2.0, false),
            row(4, 0, 1.0, false),
            row(9, 0, 4.0, false),
        ]);
        let n = t.normalise();
        assert_eq!(n.episode, vec![0, 0, 1, 1]);
        assert_eq!(n.step, vec![0, 2, 0, 1]);
        assert_eq!(n.reward, vec![1.0, 2.0, 4.0, 3.0]);
        assert_eq!(n.obs, vec![1.0, 2.0, 2.0, 3.0, 4.0, 5.0, 3.0, 4.0]);
        assert_eq!(n.terminated, vec![false, false, false, true]);
        // Episode 4's last kept row had no flag: the dataset's episode ends there.
        assert_eq!(n.truncated, vec![false, true, false, false]);
    }

    /// Renumbering in pieces is renumbering at once, and another input's
    /// first episode is new even when its source number is the last one's.
    #[test]
    fn episodes_are_renumbered_across_pieces_and_inputs() {
        let mut ep = Episodes::default();
        let mut a = build(&[row(5, 0, 1.0, false), row(5, 1, 1.0, false)]);
        let mut b = build(&[row(5, 2, 1.0, false), row(8, 0, 1.0, false)]);
        let mut c = build(&[row(8, 0, 1.0, false), row(2, 0, 1.0, false)]);
        ep.renumber(&mut a);
        ep.renumber(&mut b);
        ep.next_input();
        ep.renumber(&mut c);
        assert_eq!(
            (a.episode, b.episode, c.episode),
            (vec![0, 0], vec![0, 1], vec![2, 3])
        );
        assert_eq!(ep.count(), 4);
    }

    #[test]
    fn record_batch_round_trip() {
        let t = build(&[row(0, 0, 1.0, false), row(0, 1, 2.0, true)]).normalise();
        let batch = t.to_record_batch(0, t.len()).unwrap();
        assert_eq!(batch.schema().as_ref(), &arrow_schema(2, 1));
        let mut back = Transitions::new(2, 1);
        back.extend_from_batch(&batch).unwrap();
        assert_eq!(back, t);
        let mut wrong = Transitions::new(3, 1);
        assert!(wrong.extend_from_batch(&batch).is_err());
    }

    /// A batch as another writer may give it: columns reversed, list items
    /// named `element` and nullable (pyarrow's default), no `timestamp_ns`.
    fn foreign(batch: &RecordBatch) -> (Vec<Arc<Field>>, Vec<ArrayRef>) {
        let element = Arc::new(Field::new("element", DataType::Float32, true));
        let (mut fields, mut cols) = (vec![], vec![]);
        for (f, c) in batch.schema().fields().iter().zip(batch.columns()).rev() {
            if f.name() == "timestamp_ns" {
                continue;
            }
            let c: ArrayRef = match c.as_any().downcast_ref::<FixedSizeListArray>() {
                Some(l) => Arc::new(
                    FixedSizeListArray::try_new(
                        element.clone(),
                        l.value_length(),
                        l.values().clone(),
                        None,
                    )
                    .unwrap(),
                ),
                None => c.clone(),
            };
            fields.push(Arc::new(Field::new(f.name(), c.data_type().clone(), true)));
            cols.push(c);
        }
        (fields, cols)
    }

    #[test]
    fn columns_by_name_any_item_name_and_no_timestamps() {
        let t = build(&[row(0, 0, 1.0, false), row(0, 1, 2.0, true)]).normalise();
        let (fields, cols) = foreign(&t.to_record_batch(0, t.len()).unwrap());
        let batch = RecordBatch::try_new(Arc::new(Schema::new(fields)), cols).unwrap();
        let mut back = Transitions::new(2, 1);
        back.extend_from_batch(&batch).unwrap();
        assert_eq!(back, t);
    }

    #[test]
    fn nulls_missing_and_extra_columns_are_named() {
        let t = build(&[row(0, 0, 1.0, false), row(0, 1, 2.0, true)]).normalise();
        let (fields, cols) = foreign(&t.to_record_batch(0, t.len()).unwrap());
        let at = |name: &str| fields.iter().position(|f| f.name() == name).unwrap();
        let read = |fields: Vec<Arc<Field>>, cols: Vec<ArrayRef>| {
            let batch = RecordBatch::try_new(Arc::new(Schema::new(fields)), cols).unwrap();
            Transitions::new(2, 1)
                .extend_from_batch(&batch)
                .unwrap_err()
        };
        let mut c = cols.clone();
        c[at("reward")] = Arc::new(Float32Array::from(vec![Some(1.0), None]));
        assert_eq!(read(fields.clone(), c), "column `reward` has nulls");
        let obs = at("obs");
        let mut c = cols.clone();
        let values = Float32Array::from(vec![Some(1.0), None, Some(2.0), Some(3.0)]);
        let element = Arc::new(Field::new("element", DataType::Float32, true));
        c[obs] = Arc::new(FixedSizeListArray::try_new(element, 2, Arc::new(values), None).unwrap());
        assert_eq!(read(fields.clone(), c), "column `obs` has nulls");
        let (mut f, mut c) = (fields.clone(), cols.clone());
        f.remove(at("step"));
        c.remove(at("step"));
        assert_eq!(read(f, c), "column `step` is missing");
        let (mut f, mut c) = (fields.clone(), cols.clone());
        f.push(Arc::new(Field::new("extra", DataType::UInt32, false)));
        c.push(Arc::new(UInt32Array::from(vec![0, 1])));
        assert!(read(f, c).starts_with("column `extra` is not in the lvrep transition schema"));
    }
}
