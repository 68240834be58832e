//! A bounds check of a Parquet footer (Thrift compact protocol) before it
//! reaches polars: polars' footer reader reserves whatever a list length
//! says (`Vec::with_capacity`), so a corrupt length of 2^31 elements asks for
//! 16 GB and aborts the process under a memory limit. This walker reads the
//! footer's structure without allocating and refuses any list, set, map or
//! binary whose declared size cannot fit in the bytes that remain (every
//! element takes at least one byte), nesting deeper than 64, and unknown
//! types. It checks structure only; polars still decodes the values.

/// Why a footer was refused (with the byte offset inside the footer).
pub type FooterError = String;

const MAX_DEPTH: usize = 64;

struct Walk<'a> {
    b: &'a [u8],
    at: usize,
}

impl Walk<'_> {
    fn err(&self, what: &str) -> FooterError {
        format!(
            "corrupt Parquet footer at byte {} of {}: {what}",
            self.at,
            self.b.len()
        )
    }
    fn byte(&mut self) -> Result<u8, FooterError> {
        let v = *self.b.get(self.at).ok_or_else(|| self.err("ends early"))?;
        self.at += 1;
        Ok(v)
    }
    fn skip(&mut self, n: usize) -> Result<(), FooterError> {
        if n > self.b.len() - self.at {
            return Err(self.err(&format!(
                "{n} bytes declared, {} remain",
                self.b.len() - self.at
            )));
        }
        self.at += n;
        Ok(())
    }
    fn varint(&mut self) -> Result<u64, FooterError> {
        let mut v = 0u64;
        for shift in (0..70).step_by(7) {
            let b = self.byte()?;
            if shift == 63 && b > 1 {
                return Err(self.err("varint overflows 64 bits"));
            }
            v |= u64::from(b & 0x7f) << shift;
            if b & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err(self.err("varint longer than 10 bytes"))
    }
    /// A declared element count that must fit in the remaining bytes.
    fn count(&mut self, n: u64, what: &str) -> Result<usize, FooterError> {
        let left = (self.b.len() - self.at) as u64;
        if n > left {
            return Err(self.err(&format!("{what} of {n} elements in {left} remaining bytes")));
        }
        Ok(n as usize)
    }
    fn value(&mut self, ty: u8, depth: usize) -> Result<(), FooterError> {
        if depth > MAX_DEPTH {
            return Err(self.err("nesting deeper than 64"));
        }
        match ty {
            1 | 2 => Ok(()), // bool in a field header
            3 => self.skip(1),
            4..=6 => self.varint().map(|_| ()),
            7 => self.skip(8),
            8 => {
                let n = self.varint()?;
                let n = self.count(n, "binary")?;
                self.skip(n)
            }
            9 | 10 => {
                let h = self.byte()?;
                let (size, et) = (h >> 4, h & 0x0f);
                let n = if size == 15 {
                    self.varint()?
                } else {
                    u64::from(size)
                };
                let n = self.count(n, "list")?;
                for _ in 0..n {
                    // Booleans in a list take one byte each.
                    if et == 1 || et == 2 {
                        self.skip(1)?;
                    } else {
                        self.value(et, depth + 1)?;
                    }
                }
                Ok(())
            }
            11 => {
                let n = self.varint()?;
                let n = self.count(n, "map")?;
                if n > 0 {
                    let kv = self.byte()?;
                    for _ in 0..n {
                        self.value(kv >> 4, depth + 1)?;
                        self.value(kv & 0x0f, depth + 1)?;
                    }
                }
                Ok(())
            }
            12 => self.fields(depth + 1),
            13 => self.skip(16), // UUID
            t => Err(self.err(&format!("unknown type {t}"))),
        }
    }
    fn fields(&mut self, depth: usize) -> Result<(), FooterError> {
        if depth > MAX_DEPTH {
            return Err(self.err("nesting deeper than 64"));
        }
        loop {
            let h = self.byte()?;
            if h == 0 {
                return Ok(());
            }
            if h >> 4 == 0 {
                self.varint()?; // explicit field id
            }
            self.value(h & 0x0f, depth)?;
        }
    }
}

/// Checks the Thrift structure of a Parquet footer (the FileMetaData bytes).
pub fn check_footer(meta: &[u8]) -> Result<(), FooterError> {
    let mut w = Walk { b: meta, at: 0 };
    w.fields(0)?;
    Ok(())
}

/// The footer length of a Parquet file of `file_len` bytes from its last 8
/// bytes (u32 little-endian length, then the `PAR1` magic).
pub fn footer_len(file_len: u64, tail: &[u8; 8]) -> Result<u64, FooterError> {
    if file_len < 12 || &tail[4..] != b"PAR1" {
        return Err(format!(
            "not a Parquet file (no PAR1 magic at its end, {file_len} bytes)"
        ));
    }
    let len = u64::from(u32::from_le_bytes([tail[0], tail[1], tail[2], tail[3]]));
    if len > file_len - 12 {
        return Err(format!(
            "corrupt Parquet file: footer length {len} exceeds the file ({file_len} bytes)"
        ));
    }
    Ok(len)
}

/// The footer of a whole Parquet file held in memory (the metadata bytes).
pub fn footer(file: &[u8]) -> Result<&[u8], FooterError> {
    let n = file.len();
    let tail: &[u8; 8] = file
        .get(n.saturating_sub(8)..)
        .and_then(|t| t.try_into().ok())
        .ok_or_else(|| format!("not a Parquet file ({n} bytes)"))?;
    let len = footer_len(n as u64, tail)? as usize;
    if &file[..4] != b"PAR1" {
        return Err("not a Parquet file (no PAR1 magic at its start)".into());
    }
    Ok(&file[n - 8 - len..n - 8])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nested_structures_pass_and_oversized_lengths_fail() {
        // struct { 1: i32 5, 2: list<i64> [1, 2], 3: binary "ab", 4: struct { 1: true } }
        let ok = [
            0x15, 0x0a, // field 1 i32 zigzag(5)
            0x19, 0x26, 0x02, 0x04, // field 2 list, 2 x i64
            0x18, 0x02, b'a', b'b', // field 3 binary
            0x1c, 0x11, 0x00, // field 4 struct { field 1 bool true } stop
            0x00,
        ];
        check_footer(&ok).expect("valid");
        // A list that claims 2^31 elements.
        let big = [0x19, 0xf6, 0x80, 0x80, 0x80, 0x80, 0x08, 0x00];
        let e = check_footer(&big).expect_err("huge list");
        assert!(e.contains("list of 2147483648 elements"), "{e}");
        // A binary longer than the footer, truncation, deep nesting.
        assert!(check_footer(&[0x18, 0x7f, 0x00]).is_err());
        assert!(check_footer(&ok[..5]).is_err());
        let deep: Vec<u8> = std::iter::repeat_n(0x1c, 200).collect();
        assert!(check_footer(&deep).expect_err("deep").contains("deeper"));
    }

    #[test]
    fn every_golden_parquet_footer_passes() {
        let d = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/golden");
        let mut n = 0;
        for e in std::fs::read_dir(d).expect("dir").flatten() {
            if e.path().extension().is_some_and(|x| x == "parquet") {
                let b = std::fs::read(e.path()).expect("read");
                check_footer(footer(&b).expect("footer")).expect("valid footer");
                n += 1;
            }
        }
        assert!(n >= 4);
    }
}
