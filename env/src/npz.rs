//! A small `.npz` reader and writer (numpy's zip of `.npy` arrays, stored
//! uncompressed as `np.savez` does), so recordings open with numpy alone:
//! `np.load("run.npz")`.
use std::collections::BTreeMap;
use std::io::{Read, Seek, Write};
use std::path::Path;

/// An error reading or writing an `.npz` file.
#[derive(Debug, thiserror::Error)]
pub enum NpzError {
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
    #[error("zip: {0}")]
    Zip(#[from] zip::result::ZipError),
    #[error("array {name}: {msg}")]
    Format { name: String, msg: String },
    #[error("missing array {0:?}")]
    Missing(String),
}

/// The element data of an array.
#[derive(Debug, Clone, PartialEq)]
pub enum Data {
    F64(Vec<f64>),
    F32(Vec<f32>),
    I64(Vec<i64>),
    Bool(Vec<bool>),
    /// A unicode string array (`<U`), one entry per element.
    Str(Vec<String>),
}

/// One array: shape and data (C order).
#[derive(Debug, Clone, PartialEq)]
pub struct Array {
    pub shape: Vec<usize>,
    pub data: Data,
}

impl Array {
    pub fn f64(shape: Vec<usize>, v: Vec<f64>) -> Array {
        Array { shape, data: Data::F64(v) }
    }
    pub fn f32(shape: Vec<usize>, v: Vec<f32>) -> Array {
        Array { shape, data: Data::F32(v) }
    }
    pub fn i64(shape: Vec<usize>, v: Vec<i64>) -> Array {
        Array { shape, data: Data::I64(v) }
    }
    pub fn bool(shape: Vec<usize>, v: Vec<bool>) -> Array {
        Array { shape, data: Data::Bool(v) }
    }
    pub fn str(s: &str) -> Array {
        Array { shape: vec![], data: Data::Str(vec![s.to_string()]) }
    }
}

/// Named arrays, as `np.savez(**arrays)` takes them.
pub type Npz = BTreeMap<String, Array>;

fn header(descr: &str, shape: &[usize]) -> Vec<u8> {
    let shape_s = match shape.len() {
        0 => "()".to_string(),
        1 => format!("({},)", shape[0]),
        _ => format!("({})", shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")),
    };
    let mut h = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_s}, }}");
    // magic(6) + version(2) + len(2) + header + '\n' is a multiple of 64.
    while (10 + h.len() + 1) % 64 != 0 {
        h.push(' ');
    }
    h.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(h.len() as u16).to_le_bytes());
    out.extend_from_slice(h.as_bytes());
    out
}

fn encode(a: &Array) -> Vec<u8> {
    match &a.data {
        Data::F64(v) => {
            let mut o = header("<f8", &a.shape);
            v.iter().for_each(|x| o.extend_from_slice(&x.to_le_bytes()));
            o
        }
        Data::F32(v) => {
            let mut o = header("<f4", &a.shape);
            v.iter().for_each(|x| o.extend_from_slice(&x.to_le_bytes()));
            o
        }
        Data::I64(v) => {
            let mut o = header("<i8", &a.shape);
            v.iter().for_each(|x| o.extend_from_slice(&x.to_le_bytes()));
            o
        }
        Data::Bool(v) => {
            let mut o = header("|b1", &a.shape);
            o.extend(v.iter().map(|&b| b as u8));
            o
        }
        Data::Str(v) => {
            let width = v.iter().map(|s| s.chars().count()).max().unwrap_or(0).max(1);
            let mut o = header(&format!("<U{width}"), &a.shape);
            for s in v {
                let mut n = 0;
                for c in s.chars() {
                    o.extend_from_slice(&(c as u32).to_le_bytes());
                    n += 1;
                }
                for _ in n..width {
                    o.extend_from_slice(&0u32.to_le_bytes());
                }
            }
            o
        }
    }
}

/// Writes `arrays` to `path` as an uncompressed `.npz`, atomically
/// ([`maxent_proto::write_atomic_with`]).
pub fn write(path: &Path, arrays: &Npz) -> Result<(), NpzError> {
    maxent_proto::write_atomic_with(path, |f| {
        let mut z = zip::ZipWriter::new(std::io::BufWriter::new(f));
        let opts = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Stored)
            .large_file(true);
        for (name, a) in arrays {
            z.start_file(format!("{name}.npy"), opts).map_err(std::io::Error::other)?;
            z.write_all(&encode(a))?;
        }
        z.finish().map_err(std::io::Error::other)?.flush()
    })?;
    Ok(())
}

fn format_err(name: &str, msg: impl Into<String>) -> NpzError {
    NpzError::Format { name: name.to_string(), msg: msg.into() }
}

/// Pulls the value of `'key': value` out of a header dict string.
fn header_field<'a>(h: &'a str, key: &str) -> Option<&'a str> {
    let k = format!("'{key}':");
    let start = h.find(&k)? + k.len();
    let rest = h[start..].trim_start();
    if let Some(r) = rest.strip_prefix('(') {
        let end = r.find(')')?;
        Some(&r[..end])
    } else {
        let end = rest.find(',').unwrap_or(rest.len());
        Some(rest[..end].trim().trim_matches('\''))
    }
}

fn decode(name: &str, bytes: &[u8]) -> Result<Array, NpzError> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(format_err(name, "not a .npy array"));
    }
    let (hlen, hstart) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12),
        v => return Err(format_err(name, format!("unsupported .npy version {v}"))),
    };
    let h = std::str::from_utf8(bytes.get(hstart..hstart + hlen).ok_or_else(|| format_err(name, "truncated header"))?)
        .map_err(|_| format_err(name, "header is not text"))?;
    let descr = header_field(h, "descr").ok_or_else(|| format_err(name, "no descr"))?;
    if header_field(h, "fortran_order") != Some("False") {
        return Err(format_err(name, "only C-order arrays are supported"));
    }
    let shape: Vec<usize> = header_field(h, "shape")
        .ok_or_else(|| format_err(name, "no shape"))?
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().map_err(|_| format_err(name, format!("bad shape entry {s:?}"))))
        .collect::<Result<_, _>>()?;
    let n: usize = shape.iter().product();
    let body = &bytes[hstart + hlen..];
    let need = |size: usize| -> Result<&[u8], NpzError> {
        body.get(..n * size).ok_or_else(|| format_err(name, "truncated data"))
    };
    let data = match descr {
        "<f8" => Data::F64(need(8)?.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect()),
        "<f4" => Data::F32(need(4)?.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect()),
        "<i8" => Data::I64(need(8)?.chunks_exact(8).map(|c| i64::from_le_bytes(c.try_into().unwrap())).collect()),
        "|b1" => Data::Bool(need(1)?.iter().map(|&b| b != 0).collect()),
        d if d.starts_with("<U") => {
            let w: usize = d[2..].parse().map_err(|_| format_err(name, format!("bad dtype {d}")))?;
            let raw = need(4 * w)?;
            Data::Str(
                raw.chunks_exact(4 * w.max(1))
                    .map(|c| {
                        c.chunks_exact(4)
                            .map(|u| u32::from_le_bytes(u.try_into().unwrap()))
                            .take_while(|&u| u != 0)
                            .filter_map(char::from_u32)
                            .collect()
                    })
                    .collect(),
            )
        }
        d => return Err(format_err(name, format!("unsupported dtype {d}"))),
    };
    Ok(Array { shape, data })
}

/// Reads every array of an `.npz` file.
pub fn read(path: &Path) -> Result<Npz, NpzError> {
    read_from(std::fs::File::open(path)?)
}

/// Reads every array of an `.npz` from a reader.
pub fn read_from<R: Read + Seek>(r: R) -> Result<Npz, NpzError> {
    let mut z = zip::ZipArchive::new(r)?;
    let mut out = Npz::new();
    for i in 0..z.len() {
        let mut f = z.by_index(i)?;
        let name = f.name().trim_end_matches(".npy").to_string();
        let mut bytes = Vec::new();
        f.read_to_end(&mut bytes)?;
        out.insert(name.clone(), decode(&name, &bytes)?);
    }
    Ok(out)
}

/// Typed access to a loaded `.npz`.
pub trait NpzExt {
    fn f64s(&self, name: &str) -> Result<(&[usize], &[f64]), NpzError>;
    fn f32s(&self, name: &str) -> Result<(&[usize], &[f32]), NpzError>;
    fn i64s(&self, name: &str) -> Result<(&[usize], &[i64]), NpzError>;
    fn bools(&self, name: &str) -> Result<(&[usize], &[bool]), NpzError>;
    fn string(&self, name: &str) -> Result<&str, NpzError>;
}

macro_rules! typed {
    ($fn:ident, $variant:ident, $t:ty) => {
        fn $fn(&self, name: &str) -> Result<(&[usize], &[$t]), NpzError> {
            match self.get(name) {
                Some(Array { shape, data: Data::$variant(v) }) => Ok((shape, v)),
                Some(_) => Err(format_err(name, concat!("expected dtype ", stringify!($t)))),
                None => Err(NpzError::Missing(name.into())),
            }
        }
    };
}

impl NpzExt for Npz {
    typed!(f64s, F64, f64);
    typed!(f32s, F32, f32);
    typed!(i64s, I64, i64);
    typed!(bools, Bool, bool);
    fn string(&self, name: &str) -> Result<&str, NpzError> {
        match self.get(name) {
            Some(Array { data: Data::Str(v), .. }) if v.len() == 1 => Ok(&v[0]),
            Some(_) => Err(format_err(name, "expected one string")),
            None => Err(NpzError::Missing(name.into())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip() {
        let mut a = Npz::new();
        a.insert("x".into(), Array::f64(vec![2, 3], vec![1.0, 2.0, 3.0, 4.0, 5.0, f64::MIN_POSITIVE]));
        a.insert("y".into(), Array::f32(vec![2], vec![0.5, -1.25]));
        a.insert("b".into(), Array::bool(vec![3], vec![true, false, true]));
        a.insert("i".into(), Array::i64(vec![1], vec![-7]));
        a.insert("s".into(), Array::str("Hopper-v5"));
        let dir = std::env::temp_dir().join(format!("maxent-npz-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("t.npz");
        write(&p, &a).unwrap();
        let b = read(&p).unwrap();
        assert_eq!(a, b);
        assert_eq!(b.string("s").unwrap(), "Hopper-v5");
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn garbage_is_an_error() {
        assert!(decode("x", b"not numpy at all").is_err());
        let mut h = header("<f8", &[4]);
        h.extend_from_slice(&[0u8; 8]); // 1 of 4 values
        assert!(matches!(decode("x", &h), Err(NpzError::Format { .. })));
    }
}
