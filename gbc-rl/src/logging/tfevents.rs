//! A minimal TensorBoard event-file writer for scalars.
//!
//! Why not the `tensorboard-rs` crate (0.5.9): it pulls in protobuf 2.x (end of life, with
//! the RUSTSEC-2024-0437 advisory) and image 0.23, writes through `expect` (a full disk panics
//! the trainer) and has seen no release in years. Scalars need very little: an event file is
//! a TFRecord stream — `u64 length (LE) | masked crc32c(length) | payload | masked crc32c(payload)`
//! — of `tensorflow.Event` protobufs, the first carrying `file_version = "brain.Event:2"`, the
//! others `wall_time`, `step` and a `Summary` with one `Value { tag, simple_value }`.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::{Result, RlError};

const CRC32C_TABLE: [u32; 256] = {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 {
                0x82F6_3B78 ^ (c >> 1)
            } else {
                c >> 1
            };
            k += 1;
        }
        table[i] = c;
        i += 1;
    }
    table
};

/// CRC-32C (Castagnoli), as TFRecord uses.
pub fn crc32c(data: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in data {
        c = CRC32C_TABLE[((c ^ b as u32) & 0xff) as usize] ^ (c >> 8);
    }
    !c
}

/// TFRecord's masked CRC: rotate right by 15 and add a constant.
pub fn masked_crc32c(data: &[u8]) -> u32 {
    crc32c(data).rotate_right(15).wrapping_add(0xa282_ead8)
}

fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn put_bytes_field(out: &mut Vec<u8>, field: u32, bytes: &[u8]) {
    put_varint(out, ((field << 3) | 2) as u64);
    put_varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

/// Encodes an `Event` with `wall_time`, `step` and either `file_version` or a one-value scalar
/// `Summary`.
fn encode_event(
    wall_time: f64,
    step: i64,
    file_version: Option<&str>,
    scalar: Option<(&str, f32)>,
) -> Vec<u8> {
    let mut e = Vec::with_capacity(64);
    e.push(0x09); // field 1, 64-bit
    e.extend_from_slice(&wall_time.to_le_bytes());
    e.push(0x10); // field 2, varint
    put_varint(&mut e, step as u64);
    if let Some(v) = file_version {
        put_bytes_field(&mut e, 3, v.as_bytes());
    }
    if let Some((tag, value)) = scalar {
        let mut val = Vec::with_capacity(tag.len() + 8);
        put_bytes_field(&mut val, 1, tag.as_bytes());
        val.push(0x15); // field 2, 32-bit: simple_value
        val.extend_from_slice(&value.to_le_bytes());
        let mut summary = Vec::with_capacity(val.len() + 4);
        put_bytes_field(&mut summary, 1, &val);
        put_bytes_field(&mut e, 5, &summary);
    }
    e
}

fn now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// Appends scalar events to `events.out.tfevents.<unix time>.<host>` in a log directory.
pub struct EventWriter {
    path: PathBuf,
    out: BufWriter<File>,
}

impl EventWriter {
    pub fn create(log_dir: impl AsRef<Path>) -> Result<Self> {
        let dir = log_dir.as_ref();
        std::fs::create_dir_all(dir).map_err(|e| RlError::io(dir, e))?;
        let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .ok()
            .map(|h| h.trim().to_string())
            .filter(|h| !h.is_empty() && !h.contains('/'))
            .unwrap_or_else(|| "localhost".into());
        let t = now();
        let path = dir.join(format!("events.out.tfevents.{}.{host}", t as u64));
        let file = File::create(&path).map_err(|e| RlError::io(&path, e))?;
        let mut w = Self {
            path,
            out: BufWriter::new(file),
        };
        w.write_record(&encode_event(t, 0, Some("brain.Event:2"), None))?;
        w.flush()?;
        Ok(w)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn write_record(&mut self, payload: &[u8]) -> Result<()> {
        let len = (payload.len() as u64).to_le_bytes();
        let mut rec = Vec::with_capacity(payload.len() + 16);
        rec.extend_from_slice(&len);
        rec.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
        rec.extend_from_slice(payload);
        rec.extend_from_slice(&masked_crc32c(payload).to_le_bytes());
        self.out
            .write_all(&rec)
            .map_err(|e| RlError::io(&self.path, e))
    }

    /// One scalar at `step`. Non-finite values are written as they are (TensorBoard shows NaN).
    pub fn add_scalar(&mut self, tag: &str, value: f64, step: i64) -> Result<()> {
        self.write_record(&encode_event(now(), step, None, Some((tag, value as f32))))
    }

    pub fn flush(&mut self) -> Result<()> {
        self.out.flush().map_err(|e| RlError::io(&self.path, e))
    }
}

/// A scalar read back from an event file: `(step, tag, value)`.
pub type ScalarEvent = (i64, String, f32);

/// Reads the scalar events of a file written by [`EventWriter`], checking every CRC. Used by the
/// tests and handy for quick inspection without TensorBoard.
pub fn read_scalars(path: impl AsRef<Path>) -> Result<Vec<ScalarEvent>> {
    let path = path.as_ref();
    let data = std::fs::read(path).map_err(|e| RlError::io(path, e))?;
    let bad = |m: &str| RlError::Checkpoint {
        path: path.to_path_buf(),
        field: "record".into(),
        message: m.into(),
    };
    let mut out = Vec::new();
    let mut i = 0usize;
    while i < data.len() {
        let header = data.get(i..i + 12).ok_or_else(|| bad("truncated header"))?;
        let len_bytes = &header[..8];
        let crc = u32::from_le_bytes([header[8], header[9], header[10], header[11]]);
        if crc != masked_crc32c(len_bytes) {
            return Err(bad("length CRC mismatch"));
        }
        let mut lb = [0u8; 8];
        lb.copy_from_slice(len_bytes);
        let len = u64::from_le_bytes(lb) as usize;
        let payload = data
            .get(i + 12..i + 12 + len)
            .ok_or_else(|| bad("truncated payload"))?;
        let c = data
            .get(i + 12 + len..i + 16 + len)
            .ok_or_else(|| bad("truncated payload CRC"))?;
        if u32::from_le_bytes([c[0], c[1], c[2], c[3]]) != masked_crc32c(payload) {
            return Err(bad("payload CRC mismatch"));
        }
        if let Some(ev) = decode_scalar_event(payload) {
            out.push(ev);
        }
        i += 16 + len;
    }
    Ok(out)
}

fn get_varint(b: &[u8], i: &mut usize) -> Option<u64> {
    let mut v = 0u64;
    for shift in (0..64).step_by(7) {
        let byte = *b.get(*i)?;
        *i += 1;
        v |= ((byte & 0x7f) as u64) << shift;
        if byte & 0x80 == 0 {
            return Some(v);
        }
    }
    None
}

/// Iterates `(field, wire type, bytes-or-fixed payload)` over a protobuf message.
fn fields(b: &[u8]) -> Option<Vec<(u32, &[u8], u64)>> {
    let mut i = 0;
    let mut v = Vec::new();
    while i < b.len() {
        let key = get_varint(b, &mut i)?;
        let (field, wire) = ((key >> 3) as u32, key & 7);
        match wire {
            0 => {
                let x = get_varint(b, &mut i)?;
                v.push((field, &b[0..0], x));
            }
            1 => {
                v.push((field, b.get(i..i + 8)?, 0));
                i += 8;
            }
            2 => {
                let n = get_varint(b, &mut i)? as usize;
                v.push((field, b.get(i..i + n)?, 0));
                i += n;
            }
            5 => {
                v.push((field, b.get(i..i + 4)?, 0));
                i += 4;
            }
            _ => return None,
        }
    }
    Some(v)
}

fn decode_scalar_event(payload: &[u8]) -> Option<ScalarEvent> {
    let ev = fields(payload)?;
    let step = ev
        .iter()
        .find(|f| f.0 == 2)
        .map(|f| f.2 as i64)
        .unwrap_or(0);
    let summary = ev.iter().find(|f| f.0 == 5)?.1;
    let value = fields(summary)?.into_iter().find(|f| f.0 == 1)?.1;
    let vf = fields(value)?;
    let tag = String::from_utf8(vf.iter().find(|f| f.0 == 1)?.1.to_vec()).ok()?;
    let raw = vf.iter().find(|f| f.0 == 2)?.1;
    Some((
        step,
        tag,
        f32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]]),
    ))
}
