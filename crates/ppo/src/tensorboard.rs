//! A minimal TensorBoard event-file writer (scalars only).
//!
//! Record framing (TensorFlow `core/lib/io/record_writer`): `u64 length (LE)`,
//! `u32 masked_crc32c(length bytes)`, `data`, `u32 masked_crc32c(data)`, with
//! `masked = ((crc >> 15) | (crc << 17)) + 0xa282ead8`. `data` is a protobuf `Event`:
//! `wall_time` (field 1, double), `step` (2, int64), `file_version` (3, string) or `summary`
//! (5, `Summary { repeated Value value = 1 }`, `Value { string tag = 1; float simple_value = 2 }`).
//! Written by hand because it is ~100 lines and no small, maintained crate does only this.

use crate::error::{PpoError, Result};
use std::io::Write;
use std::path::{Path, PathBuf};

const CASTAGNOLI_REFLECTED: u32 = 0x82f6_3b78;

fn crc32c_table() -> [u32; 256] {
    let mut t = [0u32; 256];
    for (i, slot) in t.iter_mut().enumerate() {
        let mut c = i as u32;
        for _ in 0..8 {
            c = if c & 1 != 0 { (c >> 1) ^ CASTAGNOLI_REFLECTED } else { c >> 1 };
        }
        *slot = c;
    }
    t
}

/// CRC-32C (Castagnoli), as used by TFRecord.
pub fn crc32c(data: &[u8]) -> u32 {
    static TABLE: std::sync::OnceLock<[u32; 256]> = std::sync::OnceLock::new();
    let t = TABLE.get_or_init(crc32c_table);
    let mut c = !0u32;
    for &b in data {
        c = t[((c ^ b as u32) & 0xff) as usize] ^ (c >> 8);
    }
    !c
}

fn masked_crc(data: &[u8]) -> u32 {
    let c = crc32c(data);
    (c.rotate_right(15)).wrapping_add(0xa282_ead8)
}

fn varint(mut v: u64, out: &mut Vec<u8>) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn event(wall_time: f64, step: i64, body: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
    let mut e = vec![0x09];
    e.extend_from_slice(&wall_time.to_le_bytes());
    e.push(0x10);
    varint(step as u64, &mut e);
    body(&mut e);
    e
}

fn framed(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut r = Vec::with_capacity(data.len() + 16);
    r.extend_from_slice(&len);
    r.extend_from_slice(&masked_crc(&len).to_le_bytes());
    r.extend_from_slice(data);
    r.extend_from_slice(&masked_crc(data).to_le_bytes());
    r
}

pub struct EventWriter {
    path: PathBuf,
    file: std::fs::File,
    written: u64,
}

impl EventWriter {
    pub const FILE_NAME: &'static str = "events.out.tfevents.bppo";

    /// Opens `dir/events.out.tfevents.bppo`, cut back to `keep_bytes` (0: a new file with a version
    /// record), and appends from there.
    pub fn open(dir: &Path, keep_bytes: u64) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(PpoError::io(format!("creating {}", dir.display())))?;
        let path = dir.join(Self::FILE_NAME);
        let opening = || PpoError::io(format!("opening {}", path.display()));
        let file =
            std::fs::OpenOptions::new().create(true).write(true).truncate(false).open(&path).map_err(opening())?;
        file.set_len(keep_bytes).map_err(opening())?;
        use std::io::Seek;
        let mut file = file;
        file.seek(std::io::SeekFrom::Start(keep_bytes)).map_err(opening())?;
        let mut w = Self { path, file, written: keep_bytes };
        if keep_bytes == 0 {
            let e = event(now(), 0, |e| {
                let v = b"brain.Event:2";
                e.push(0x1a);
                varint(v.len() as u64, e);
                e.extend_from_slice(v);
            });
            w.append(&framed(&e))?;
        }
        Ok(w)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    pub fn bytes_written(&self) -> u64 {
        self.written
    }

    fn append(&mut self, rec: &[u8]) -> Result<()> {
        let path = &self.path;
        self.file
            .write_all(rec)
            .and_then(|_| self.file.sync_data())
            .map_err(PpoError::io(format!("writing {}", path.display())))?;
        self.written += rec.len() as u64;
        Ok(())
    }

    /// One event holding every scalar of a step (non-finite values are skipped).
    pub fn write_scalars(&mut self, step: i64, scalars: &[(&str, f64)]) -> Result<()> {
        let mut summary = Vec::new();
        for (tag, v) in scalars {
            if !v.is_finite() {
                continue;
            }
            let mut val = vec![0x0a];
            varint(tag.len() as u64, &mut val);
            val.extend_from_slice(tag.as_bytes());
            val.push(0x15);
            val.extend_from_slice(&(*v as f32).to_le_bytes());
            summary.push(0x0a);
            varint(val.len() as u64, &mut summary);
            summary.extend_from_slice(&val);
        }
        let e = event(now(), step, |e| {
            e.push(0x2a);
            varint(summary.len() as u64, e);
            e.extend_from_slice(&summary);
        });
        self.append(&framed(&e))
    }
}

fn now() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_check_value() {
        // The standard check value of CRC-32C.
        assert_eq!(crc32c(b"123456789"), 0xe306_9283);
        assert_eq!(crc32c(b""), 0);
    }

    #[test]
    fn records_are_framed_and_resumable() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = EventWriter::open(dir.path(), 0).unwrap();
        let after_version = w.bytes_written();
        w.write_scalars(5, &[("a/b", 1.5), ("nan", f64::NAN)]).unwrap();
        let bytes = std::fs::read(w.path()).unwrap();
        assert_eq!(bytes.len() as u64, w.bytes_written());
        // Walk the records and check every CRC.
        let mut off = 0;
        let mut n = 0;
        while off < bytes.len() {
            let len = u64::from_le_bytes(bytes[off..off + 8].try_into().unwrap()) as usize;
            assert_eq!(
                u32::from_le_bytes(bytes[off + 8..off + 12].try_into().unwrap()),
                masked_crc(&bytes[off..off + 8])
            );
            let data = &bytes[off + 12..off + 12 + len];
            assert_eq!(u32::from_le_bytes(bytes[off + 12 + len..off + 16 + len].try_into().unwrap()), masked_crc(data));
            off += 16 + len;
            n += 1;
        }
        assert_eq!(n, 2);
        drop(w);
        let w2 = EventWriter::open(dir.path(), after_version).unwrap();
        assert_eq!(std::fs::metadata(w2.path()).unwrap().len(), after_version);
    }
}
