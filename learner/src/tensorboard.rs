//! TensorBoard event files beside `metrics.csv`: every metric of a metrics
//! row as a scalar, under the same CleanRL tag (`charts/episodic_return`,
//! `losses/qf1_loss`, ...), at step = env steps (`global_step`), so
//! `tensorboard --logdir runs` shows what `metrics.csv` holds.
//!
//! The file is TensorFlow's record format with `Event` protobufs
//! (`tensorflow/core/util/event.proto`, `summary.proto`). Only three
//! messages are written (the file version, and scalar summaries), so they
//! are encoded here, ~40 lines, rather than through a protobuf code
//! generator: the maintained writer crate (`tboard`) needs `protoc` at build
//! time, which a fresh machine does not have. The encoding is tested
//! against TensorBoard's own reader (`tests/tests/tensorboard.rs`).
//!
//! Record: `u64 length | u32 masked_crc32c(length) | data | u32 masked_crc32c(data)`, little-endian.
//! Event: `wall_time` (1, double), `step` (2, int64), `file_version` (3,
//! string) or `summary` (5, Summary); Summary: `value` (1, repeated Value);
//! Value: `tag` (1, string), `simple_value` (2, float).
use std::io::Write;
use std::path::{Path, PathBuf};

/// Writes scalar summaries to an event file in a directory.
pub struct EventWriter {
    dir: PathBuf,
    file: Option<(PathBuf, std::fs::File)>,
    /// Event files opened so far (a failed write closes the file; the next write opens a new one).
    pub files_opened: u64,
}

impl EventWriter {
    /// A writer for `dir` (the file is created at the first write).
    pub fn new(dir: &Path) -> EventWriter {
        EventWriter { dir: dir.to_path_buf(), file: None, files_opened: 0 }
    }

    /// A writer for `dir` that first removes the event files already there
    /// (a fresh run, as `metrics.csv` is truncated; a resumed run keeps them).
    pub fn fresh(dir: &Path) -> EventWriter {
        for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            if e.file_name().to_string_lossy().starts_with("events.out.tfevents.") {
                let _ = std::fs::remove_file(e.path());
            }
        }
        EventWriter::new(dir)
    }

    /// The event file being written, if open.
    pub fn path(&self) -> Option<&Path> {
        self.file.as_ref().map(|(p, _)| p.as_path())
    }

    fn open(&mut self) -> std::io::Result<&mut std::fs::File> {
        if self.file.is_none() {
            let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
            let host = std::fs::read_to_string("/etc/hostname").map(|h| h.trim().to_string()).unwrap_or_default();
            let host = if host.is_empty() || !host.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '.') { "maxent".into() } else { host };
            self.files_opened += 1;
            let path = self.dir.join(format!("events.out.tfevents.{secs:010}.{host}.{}.{}", std::process::id(), self.files_opened));
            let mut f = std::fs::OpenOptions::new().create_new(true).write(true).open(&path)?;
            if let Err(e) = f.write_all(&record(&event(wall_time(), 0, Payload::FileVersion("brain.Event:2")))) {
                // Leave no file without its version record behind (a full disk).
                let _ = std::fs::remove_file(&path);
                return Err(e);
            }
            self.file = Some((path, f));
        }
        Ok(&mut self.file.as_mut().expect("just opened").1)
    }

    /// Writes `values` as scalars at `step`, in one write. On an error the
    /// file is closed (its records so far stay readable) and the error returned.
    pub fn scalars(&mut self, step: i64, values: &[(&str, f32)]) -> std::io::Result<()> {
        if values.is_empty() {
            return Ok(());
        }
        let bytes = record(&event(wall_time(), step, Payload::Scalars(values)));
        let r = self.open().and_then(|f| f.write_all(&bytes));
        if r.is_err() {
            self.file = None;
        }
        r
    }

    /// Writes one `metrics.csv` row (`header` its column names): every
    /// column but `global_step` and `time_s` holding a finite number, at
    /// step = the row's `global_step`.
    pub fn csv_row(&mut self, header: &str, row: &str) -> std::io::Result<()> {
        let cols: Vec<&str> = header.split(',').collect();
        let cells: Vec<&str> = row.split(',').collect();
        let Some(step) = cols.iter().position(|c| *c == "global_step").and_then(|i| cells.get(i)?.parse::<i64>().ok()) else {
            return Err(std::io::Error::new(std::io::ErrorKind::InvalidInput, "a metrics row without global_step"));
        };
        let values: Vec<(&str, f32)> = cols
            .iter()
            .zip(&cells)
            .filter(|(c, _)| **c != "global_step" && **c != "time_s")
            .filter_map(|(c, v)| v.parse::<f32>().ok().filter(|x| x.is_finite()).map(|x| (*c, x)))
            .collect();
        self.scalars(step, &values)
    }
}

fn wall_time() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

enum Payload<'a> {
    FileVersion(&'a str),
    Scalars(&'a [(&'a str, f32)]),
}

fn varint(out: &mut Vec<u8>, mut x: u64) {
    while x >= 0x80 {
        out.push((x as u8) | 0x80);
        x >>= 7;
    }
    out.push(x as u8);
}

/// A length-delimited field (wire type 2).
fn bytes_field(out: &mut Vec<u8>, field: u32, b: &[u8]) {
    varint(out, ((field << 3) | 2) as u64);
    varint(out, b.len() as u64);
    out.extend_from_slice(b);
}

fn event(wall_time: f64, step: i64, p: Payload) -> Vec<u8> {
    let mut e = Vec::new();
    e.push((1 << 3) | 1); // wall_time: double
    e.extend_from_slice(&wall_time.to_le_bytes());
    if step != 0 {
        e.push(2 << 3); // step: int64 varint (two's complement for negatives)
        varint(&mut e, step as u64);
    }
    match p {
        Payload::FileVersion(v) => bytes_field(&mut e, 3, v.as_bytes()),
        Payload::Scalars(values) => {
            let mut summary = Vec::new();
            for (tag, x) in values {
                let mut v = Vec::new();
                bytes_field(&mut v, 1, tag.as_bytes());
                v.push((2 << 3) | 5); // simple_value: float (fixed32)
                v.extend_from_slice(&x.to_le_bytes());
                bytes_field(&mut summary, 1, &v);
            }
            bytes_field(&mut e, 5, &summary);
        }
    }
    e
}

/// One TFRecord: length, its masked CRC, the data, its masked CRC.
fn record(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut r = Vec::with_capacity(data.len() + 16);
    r.extend_from_slice(&len);
    r.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
    r.extend_from_slice(data);
    r.extend_from_slice(&masked_crc32c(data).to_le_bytes());
    r
}

/// CRC-32C (Castagnoli, reflected polynomial 0x82F63B78), masked as TFRecord does.
fn masked_crc32c(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 { (crc >> 1) ^ 0x82F6_3B78 } else { crc >> 1 };
        }
    }
    let crc = !crc;
    (crc.rotate_right(15)).wrapping_add(0xa282_ead8)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_matches_the_standard_check_value() {
        // CRC-32C("123456789") = 0xE3069283 (the catalogue's check value); masked as TFRecord.
        let crc = 0xE306_9283u32;
        assert_eq!(masked_crc32c(b"123456789"), crc.rotate_right(15).wrapping_add(0xa282_ead8));
    }

    #[test]
    fn a_scalar_event_encodes_as_protobuf() {
        let e = event(1.5, 300, Payload::Scalars(&[("a/b", 2.0)]));
        let mut want = vec![0x09];
        want.extend_from_slice(&1.5f64.to_le_bytes());
        want.extend_from_slice(&[0x10, 0xac, 0x02]); // step 300
        let value = [&[0x0a, 3][..], b"a/b", &[0x15], &2.0f32.to_le_bytes()].concat();
        let summary = [&[0x0a, value.len() as u8][..], &value].concat();
        want.extend_from_slice(&[0x2a, summary.len() as u8]);
        want.extend_from_slice(&summary);
        assert_eq!(e, want);
    }

    #[test]
    fn a_csv_row_becomes_scalars_at_its_global_step() {
        let dir = std::env::temp_dir().join(format!("maxent-tb-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let mut w = EventWriter::new(&dir);
        w.csv_row("global_step,charts/SPS,charts/eval_return,losses/q", "1000,12.5,,nan").unwrap();
        let bytes = std::fs::read(w.path().unwrap()).unwrap();
        let first = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let second = &bytes[16 + first..];
        let len = u64::from_le_bytes(second[..8].try_into().unwrap()) as usize;
        let data = &second[12..12 + len];
        assert_eq!(data, &event_for_test(data, 1000, &[("charts/SPS", 12.5)])[..], "only the finite cells, at step 1000");
        assert!(w.csv_row("charts/SPS", "1").is_err(), "a row without global_step is an error");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The event `data` would be with its own wall time.
    fn event_for_test(data: &[u8], step: i64, values: &[(&str, f32)]) -> Vec<u8> {
        let wall = f64::from_le_bytes(data[1..9].try_into().unwrap());
        event(wall, step, Payload::Scalars(values))
    }
}
