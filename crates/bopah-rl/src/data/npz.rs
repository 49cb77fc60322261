//! Writing NumPy `.npz` archives (an uncompressed zip of `.npy` arrays), as D4RL-style datasets
//! travel: `observations`, `actions`, `rewards`, `next_observations`, `terminals`, `timeouts`.

use std::io::{Seek, Write};

/// One array: little-endian f32 or bool, C order.
#[derive(Debug, Clone, PartialEq)]
pub enum NpyArray {
    F32 { shape: Vec<usize>, data: Vec<f32> },
    Bool { shape: Vec<usize>, data: Vec<bool> },
}

/// The `.npy` (version 1.0) encoding of an array.
pub fn npy_bytes(array: &NpyArray) -> Vec<u8> {
    let (descr, shape) = match array {
        NpyArray::F32 { shape, .. } => ("<f4", shape),
        NpyArray::Bool { shape, .. } => ("|b1", shape),
    };
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_text = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_text}, }}");
    // Magic (6) + version (2) + header length (2) + header, padded with spaces to a multiple of
    // 64 and ended by a newline.
    let unpadded = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    match array {
        NpyArray::F32 { data, .. } => {
            for x in data {
                out.extend_from_slice(&x.to_le_bytes());
            }
        }
        NpyArray::Bool { data, .. } => out.extend(data.iter().map(|b| u8::from(*b))),
    }
    out
}

/// Write named arrays as an `.npz` archive.
pub fn write_npz<W: Write + Seek>(writer: W, arrays: &[(&str, NpyArray)]) -> zip::result::ZipResult<()> {
    let mut zip = zip::ZipWriter::new(writer);
    let options = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Stored)
        .large_file(true);
    for (name, array) in arrays {
        zip.start_file(format!("{name}.npy"), options)?;
        zip.write_all(&npy_bytes(array))?;
    }
    zip.finish()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_headers_are_aligned_and_describe_the_data() {
        let bytes = npy_bytes(&NpyArray::F32 {
            shape: vec![2, 3],
            data: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.5],
        });
        assert_eq!(&bytes[..8], b"\x93NUMPY\x01\x00");
        let header_len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        assert_eq!((10 + header_len) % 64, 0);
        let header = std::str::from_utf8(&bytes[10..10 + header_len]).unwrap();
        assert!(header.contains("'descr': '<f4'") && header.contains("'shape': (2, 3)") && header.ends_with('\n'));
        let data = &bytes[10 + header_len..];
        assert_eq!(data.len(), 24);
        assert_eq!(f32::from_le_bytes(data[20..24].try_into().unwrap()), 6.5);
        let flags = npy_bytes(&NpyArray::Bool {
            shape: vec![3],
            data: vec![true, false, true],
        });
        let hl = u16::from_le_bytes([flags[8], flags[9]]) as usize;
        assert!(std::str::from_utf8(&flags[10..10 + hl])
            .unwrap()
            .contains("'shape': (3,)"));
        assert_eq!(&flags[10 + hl..], &[1, 0, 1]);
    }
}
