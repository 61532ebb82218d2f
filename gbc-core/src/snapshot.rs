//! Episode snapshots: everything an environment carries from one control step to the next (the
//! physics worlds, the component arrays, the managers' buffers, timers and random streams), as
//! named flat arrays, so that a checkpoint can hold the worlds mid-episode and a resumed run
//! continues exactly where it stopped.
//!
//! A [`Snapshot`] maps dotted keys (`managers.observation.policy.joint_vel.ring`) to typed
//! arrays. Owners write their state with a [`SnapshotWriter`] scoped to their name and read it
//! back with a [`SnapshotReader`], which checks each array's type and length against the
//! owner's current buffer (a checkpoint of another config or env count is an error naming the
//! key) and, at the end, that no key was left unread. Plain structs of arrays implement
//! [`Stateful`] with [`snapshot_fields!`](crate::snapshot_fields).

use std::collections::BTreeMap;

use crate::{CoreError, Result};

/// One flat array of a snapshot.
#[derive(Clone, Debug, PartialEq)]
pub enum Array {
    F32(Vec<f32>),
    F64(Vec<f64>),
    U64(Vec<u64>),
    /// Bytes and flags (`bool` as 0 / 1).
    U8(Vec<u8>),
}

impl Array {
    pub fn len(&self) -> usize {
        match self {
            Array::F32(v) => v.len(),
            Array::F64(v) => v.len(),
            Array::U64(v) => v.len(),
            Array::U8(v) => v.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn kind(&self) -> &'static str {
        match self {
            Array::F32(_) => "f32",
            Array::F64(_) => "f64",
            Array::U64(_) => "u64",
            Array::U8(_) => "u8",
        }
    }
}

/// Named arrays (see the module documentation).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Snapshot {
    entries: BTreeMap<String, Array>,
}

impl Snapshot {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn insert(&mut self, key: impl Into<String>, value: Array) {
        self.entries.insert(key.into(), value);
    }

    pub fn get(&self, key: &str) -> Option<&Array> {
        self.entries.get(key)
    }

    pub fn iter(&self) -> impl Iterator<Item = (&str, &Array)> {
        self.entries.iter().map(|(k, v)| (k.as_str(), v))
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Total payload in bytes (for logging the checkpoint's size).
    pub fn bytes(&self) -> usize {
        self.entries
            .values()
            .map(|a| match a {
                Array::F32(v) => 4 * v.len(),
                Array::F64(v) => 8 * v.len(),
                Array::U64(v) => 8 * v.len(),
                Array::U8(v) => v.len(),
            })
            .sum()
    }

    /// A writer of keys under `scope` (empty: top level).
    pub fn writer(&mut self, scope: &str) -> SnapshotWriter<'_> {
        SnapshotWriter {
            snap: self,
            prefix: scope.to_string(),
        }
    }

    /// A reader that consumes the keys it reads; see [`Snapshot::finish`].
    pub fn reader(&mut self, scope: &str) -> SnapshotReader<'_> {
        SnapshotReader {
            snap: self,
            prefix: scope.to_string(),
        }
    }

    /// After a restore: an error naming the first key nobody read (state of a term or manager
    /// this config does not have).
    pub fn finish(&self) -> Result<()> {
        match self.entries.keys().next() {
            None => Ok(()),
            Some(k) => Err(CoreError::Invalid {
                context: format!("episode.{k}"),
                message: "not kept by this environment's config".into(),
            }),
        }
    }
}

fn join(prefix: &str, name: &str) -> String {
    match (prefix.is_empty(), name.is_empty()) {
        (true, _) => name.to_string(),
        (_, true) => prefix.to_string(),
        _ => format!("{prefix}.{name}"),
    }
}

/// Writes keys under one scope.
pub struct SnapshotWriter<'a> {
    snap: &'a mut Snapshot,
    prefix: String,
}

impl SnapshotWriter<'_> {
    /// A writer for the keys under `name` within this scope.
    pub fn scope(&mut self, name: &str) -> SnapshotWriter<'_> {
        SnapshotWriter {
            prefix: join(&self.prefix, name),
            snap: self.snap,
        }
    }

    pub fn array(&mut self, name: &str, value: Array) {
        self.snap.insert(join(&self.prefix, name), value);
    }

    pub fn put<F: Field + ?Sized>(&mut self, name: &str, value: &F) {
        value.save(&mut self.scope(name));
    }

    pub fn f32s(&mut self, name: &str, v: &[f32]) {
        self.array(name, Array::F32(v.to_vec()));
    }

    pub fn u64s(&mut self, name: &str, v: &[u64]) {
        self.array(name, Array::U64(v.to_vec()));
    }

    pub fn f64s(&mut self, name: &str, v: &[f64]) {
        self.array(name, Array::F64(v.to_vec()));
    }

    pub fn bytes(&mut self, name: &str, v: &[u8]) {
        self.array(name, Array::U8(v.to_vec()));
    }

    pub fn bools(&mut self, name: &str, v: &[bool]) {
        self.array(name, Array::U8(v.iter().map(|&b| u8::from(b)).collect()));
    }
}

/// Reads (and consumes) keys under one scope.
pub struct SnapshotReader<'a> {
    snap: &'a mut Snapshot,
    prefix: String,
}

impl SnapshotReader<'_> {
    pub fn scope(&mut self, name: &str) -> SnapshotReader<'_> {
        SnapshotReader {
            prefix: join(&self.prefix, name),
            snap: self.snap,
        }
    }

    /// The error for key `name` of this scope.
    pub fn error(&self, name: &str, message: impl Into<String>) -> CoreError {
        CoreError::Invalid {
            context: format!("episode.{}", join(&self.prefix, name)),
            message: message.into(),
        }
    }

    /// Removes and returns the array `name`; missing is an error naming it.
    pub fn take(&mut self, name: &str) -> Result<Array> {
        let key = join(&self.prefix, name);
        self.snap
            .entries
            .remove(&key)
            .ok_or_else(|| self.error(name, "missing from the checkpoint"))
    }

    pub fn get<F: Field + ?Sized>(&mut self, name: &str, into: &mut F) -> Result<()> {
        into.load(&mut self.scope(name))
    }

    fn typed<T>(
        &mut self,
        name: &str,
        expect_len: Option<usize>,
        pick: impl FnOnce(Array) -> std::result::Result<Vec<T>, &'static str>,
        want: &str,
    ) -> Result<Vec<T>> {
        let a = self.take(name)?;
        let (kind, len) = (a.kind(), a.len());
        let v = pick(a).map_err(|_| self.error(name, format!("{kind} values, expected {want}")))?;
        if let Some(n) = expect_len
            && n != len
        {
            return Err(self.error(name, format!("{len} values, expected {n}")));
        }
        Ok(v)
    }

    /// Fills `into` (same length) from the f32 array `name` (non-finite values included: they
    /// can be state).
    pub fn f32s_into(&mut self, name: &str, into: &mut [f32]) -> Result<()> {
        let v = self.f32s(name, Some(into.len()))?;
        into.copy_from_slice(&v);
        Ok(())
    }

    /// The f32 array `name`, of length `len` when given.
    pub fn f32s(&mut self, name: &str, len: Option<usize>) -> Result<Vec<f32>> {
        let v = self.typed(
            name,
            len,
            |a| match a {
                Array::F32(v) => Ok(v),
                _ => Err(""),
            },
            "f32",
        )?;
        // NaN can be state (an invalid world's last read-out), infinities are limits: both are
        // restored as they were saved.
        Ok(v)
    }

    pub fn u64s(&mut self, name: &str, len: Option<usize>) -> Result<Vec<u64>> {
        self.typed(
            name,
            len,
            |a| match a {
                Array::U64(v) => Ok(v),
                _ => Err(""),
            },
            "u64",
        )
    }

    pub fn f64s(&mut self, name: &str, len: Option<usize>) -> Result<Vec<f64>> {
        self.typed(
            name,
            len,
            |a| match a {
                Array::F64(v) => Ok(v),
                _ => Err(""),
            },
            "f64",
        )
    }

    pub fn bytes(&mut self, name: &str, len: Option<usize>) -> Result<Vec<u8>> {
        self.typed(
            name,
            len,
            |a| match a {
                Array::U8(v) => Ok(v),
                _ => Err(""),
            },
            "u8",
        )
    }

    pub fn bools_into(&mut self, name: &str, into: &mut [bool]) -> Result<()> {
        let v = self.bytes(name, Some(into.len()))?;
        if let Some(x) = v.iter().find(|&&x| x > 1) {
            return Err(self.error(name, format!("flag value {x} (0 or 1 expected)")));
        }
        for (o, x) in into.iter_mut().zip(v) {
            *o = x == 1;
        }
        Ok(())
    }
}

/// A value that can be written to and read from a snapshot scope. Vectors keep their length on
/// restore (a different length is an error naming the key).
pub trait Field {
    fn save(&self, w: &mut SnapshotWriter);
    fn load(&mut self, r: &mut SnapshotReader) -> Result<()>;
}

/// State kept by a struct, manager or term across control steps.
pub trait Stateful {
    fn save_state(&self, w: &mut SnapshotWriter);
    fn load_state(&mut self, r: &mut SnapshotReader) -> Result<()>;
}

impl<T: Stateful> Field for T {
    fn save(&self, w: &mut SnapshotWriter) {
        self.save_state(w)
    }
    fn load(&mut self, r: &mut SnapshotReader) -> Result<()> {
        self.load_state(r)
    }
}

impl Field for Vec<f32> {
    fn save(&self, w: &mut SnapshotWriter) {
        w.f32s("", self);
    }
    fn load(&mut self, r: &mut SnapshotReader) -> Result<()> {
        r.f32s_into("", self)
    }
}

impl Field for Vec<u8> {
    fn save(&self, w: &mut SnapshotWriter) {
        w.bytes("", self);
    }
    fn load(&mut self, r: &mut SnapshotReader) -> Result<()> {
        let v = r.bytes("", Some(self.len()))?;
        self.copy_from_slice(&v);
        Ok(())
    }
}

impl Field for Vec<bool> {
    fn save(&self, w: &mut SnapshotWriter) {
        w.bools("", self);
    }
    fn load(&mut self, r: &mut SnapshotReader) -> Result<()> {
        r.bools_into("", self)
    }
}

impl Field for Vec<u32> {
    fn save(&self, w: &mut SnapshotWriter) {
        w.u64s("", &self.iter().map(|&x| x as u64).collect::<Vec<_>>());
    }
    fn load(&mut self, r: &mut SnapshotReader) -> Result<()> {
        let v = r.u64s("", Some(self.len()))?;
        for (o, x) in self.iter_mut().zip(v) {
            *o = u32::try_from(x).map_err(|_| r.error("", format!("{x} exceeds u32")))?;
        }
        Ok(())
    }
}

impl Field for Vec<u64> {
    fn save(&self, w: &mut SnapshotWriter) {
        w.u64s("", self);
    }
    fn load(&mut self, r: &mut SnapshotReader) -> Result<()> {
        let v = r.u64s("", Some(self.len()))?;
        self.copy_from_slice(&v);
        Ok(())
    }
}

impl Field for Vec<usize> {
    fn save(&self, w: &mut SnapshotWriter) {
        w.u64s("", &self.iter().map(|&x| x as u64).collect::<Vec<_>>());
    }
    fn load(&mut self, r: &mut SnapshotReader) -> Result<()> {
        let v = r.u64s("", Some(self.len()))?;
        for (o, x) in self.iter_mut().zip(v) {
            *o = usize::try_from(x).map_err(|_| r.error("", format!("{x} exceeds usize")))?;
        }
        Ok(())
    }
}

impl Field for f32 {
    fn save(&self, w: &mut SnapshotWriter) {
        w.f32s("", &[*self]);
    }
    fn load(&mut self, r: &mut SnapshotReader) -> Result<()> {
        *self = r.f32s("", Some(1))?[0];
        Ok(())
    }
}

impl Field for u64 {
    fn save(&self, w: &mut SnapshotWriter) {
        w.u64s("", &[*self]);
    }
    fn load(&mut self, r: &mut SnapshotReader) -> Result<()> {
        *self = r.u64s("", Some(1))?[0];
        Ok(())
    }
}

impl Field for u32 {
    fn save(&self, w: &mut SnapshotWriter) {
        w.u64s("", &[*self as u64]);
    }
    fn load(&mut self, r: &mut SnapshotReader) -> Result<()> {
        let x = r.u64s("", Some(1))?[0];
        *self = u32::try_from(x).map_err(|_| r.error("", format!("{x} exceeds u32")))?;
        Ok(())
    }
}

impl Field for usize {
    fn save(&self, w: &mut SnapshotWriter) {
        w.u64s("", &[*self as u64]);
    }
    fn load(&mut self, r: &mut SnapshotReader) -> Result<()> {
        let x = r.u64s("", Some(1))?[0];
        *self = usize::try_from(x).map_err(|_| r.error("", format!("{x} exceeds usize")))?;
        Ok(())
    }
}

impl Field for bool {
    fn save(&self, w: &mut SnapshotWriter) {
        w.bools("", &[*self]);
    }
    fn load(&mut self, r: &mut SnapshotReader) -> Result<()> {
        let mut b = [false];
        r.bools_into("", &mut b)?;
        *self = b[0];
        Ok(())
    }
}

impl<const N: usize> Field for [f32; N] {
    fn save(&self, w: &mut SnapshotWriter) {
        w.f32s("", self);
    }
    fn load(&mut self, r: &mut SnapshotReader) -> Result<()> {
        r.f32s_into("", self)
    }
}

/// `(name, value)` lists (per-term statistics): the values as one array, in this config's name
/// order (the length is checked, the names are not stored).
impl Field for Vec<(String, f32)> {
    fn save(&self, w: &mut SnapshotWriter) {
        w.f32s("", &self.iter().map(|(_, v)| *v).collect::<Vec<_>>());
    }
    fn load(&mut self, r: &mut SnapshotReader) -> Result<()> {
        let v = r.f32s("", Some(self.len()))?;
        for ((_, o), x) in self.iter_mut().zip(v) {
            *o = x;
        }
        Ok(())
    }
}

/// Implements [`Stateful`] for a struct by listing the fields it carries across steps (each a
/// [`Field`]: arrays, scalars, or nested `Stateful` structs, kept under the field's name).
#[macro_export]
macro_rules! snapshot_fields {
    ($ty:ty { $($field:ident),* $(,)? }) => {
        impl $crate::snapshot::Stateful for $ty {
            fn save_state(&self, w: &mut $crate::snapshot::SnapshotWriter) {
                $( w.put(stringify!($field), &self.$field); )*
            }
            fn load_state(
                &mut self,
                r: &mut $crate::snapshot::SnapshotReader,
            ) -> $crate::Result<()> {
                $( r.get(stringify!($field), &mut self.$field)?; )*
                Ok(())
            }
        }
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Default, Debug, PartialEq)]
    struct Inner {
        a: Vec<f32>,
        flags: Vec<bool>,
    }
    snapshot_fields!(Inner { a, flags });

    #[derive(Default, Debug, PartialEq)]
    struct Outer {
        inner: Inner,
        n: u64,
        len: Vec<u32>,
    }
    snapshot_fields!(Outer { inner, n, len });

    fn outer(x: f32) -> Outer {
        Outer {
            inner: Inner {
                a: vec![x, f32::NAN, f32::INFINITY],
                flags: vec![true, false],
            },
            n: u64::MAX - 3,
            len: vec![7, 8],
        }
    }

    #[test]
    fn a_struct_round_trips_and_unknown_or_missing_keys_are_named() {
        let src = outer(1.5);
        let mut snap = Snapshot::new();
        src.save_state(&mut snap.writer("env"));
        assert!(snap.get("env.inner.a").is_some());
        assert_eq!(snap.get("env.n"), Some(&Array::U64(vec![u64::MAX - 3])));

        let mut dst = Outer {
            inner: Inner {
                a: vec![0.0; 3],
                flags: vec![false; 2],
            },
            n: 0,
            len: vec![0; 2],
        };
        let mut copy = snap.clone();
        dst.load_state(&mut copy.reader("env")).unwrap();
        copy.finish().unwrap();
        assert_eq!(dst.inner.a[0], 1.5);
        assert!(dst.inner.a[1].is_nan());
        assert_eq!(
            (dst.n, &dst.len, &dst.inner.flags),
            (src.n, &src.len, &src.inner.flags)
        );

        // Another env count: the key and both lengths are named.
        let mut small = Outer {
            inner: Inner {
                a: vec![0.0; 2],
                flags: vec![false; 2],
            },
            ..Default::default()
        };
        let e = small
            .load_state(&mut snap.clone().reader("env"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("episode.env.inner.a") && e.contains("3 values, expected 2"),
            "{e}"
        );

        // A key this config does not read.
        let mut extra = snap.clone();
        extra.insert("env.term.other", Array::F32(vec![1.0]));
        let mut r = extra.clone();
        dst.load_state(&mut r.reader("env")).unwrap();
        let e = r.finish().unwrap_err().to_string();
        assert!(e.contains("episode.env.term.other"), "{e}");

        // A missing key; a wrong type.
        let mut r = Snapshot::new();
        let e = dst
            .load_state(&mut r.reader("env"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("episode.env.inner.a") && e.contains("missing"),
            "{e}"
        );
        let mut r = snap.clone();
        r.insert("env.n", Array::F32(vec![1.0]));
        let e = dst
            .load_state(&mut r.reader("env"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("episode.env.n") && e.contains("expected u64"),
            "{e}"
        );
    }
}
