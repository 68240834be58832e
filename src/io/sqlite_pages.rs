//! coworker's own reader of an SQLite 3 table b-tree, for the one scan that
//! matters: every row of a rowid table in rowid order.
//!
//! SQLite's virtual machine spends about 1 400 instructions a row walking
//! the `timestamp` index, seeking each row and converting its columns; a
//! rosbag2 recorder writes the rows in timestamp order, so the table's own
//! leaves already hold them in the order a reader needs. This module walks
//! them directly (the file format as SQLite documents it: a 100-byte
//! header, table interior pages of type 5, leaf pages of type 13, cells
//! with varint lengths, payloads that spill to overflow pages, records of
//! serial types), reading one page at a time with `pread`, so memory is a
//! page per tree level plus the largest payload.
//!
//! Nothing here trusts the file: every offset, length, page number and
//! varint is bounds-checked, the tree's depth and the pages visited are
//! capped (a cycle cannot loop), and every failure is a [`PageError`]
//! naming the page, never a panic. The caller decides what a failure
//! means; `db3` falls back to SQLite itself, whose errors the corruption
//! contract already covers.

use std::fs::File;
use std::os::unix::fs::FileExt;
use std::path::Path;

/// A structural problem on a page (or the file's header, page 0).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PageError {
    /// The page (1-based; 0 for the file header).
    pub page: u32,
    /// What was wrong.
    pub reason: String,
}

impl std::fmt::Display for PageError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "page {}: {}", self.page, self.reason)
    }
}

fn err<T>(page: u32, reason: impl Into<String>) -> Result<T, PageError> {
    Err(PageError {
        page,
        reason: reason.into(),
    })
}

/// Deeper than any real table: 4-byte page numbers and at least two
/// children per interior page give at most 32 levels.
const MAX_DEPTH: usize = 40;

/// An open database file, read a page at a time.
pub struct Db {
    file: File,
    page_size: usize,
    /// Page size less the reserved bytes at each page's end.
    usable: usize,
    /// Whole pages in the file.
    pages: u32,
    /// Read-ahead: (first page, the bytes of the pages from it). Leaves of
    /// a table written in order lie in file order, so reading 64 KiB at a
    /// time costs a sixteenth of the system calls of a page at a time.
    ahead: std::cell::RefCell<(u32, Vec<u8>)>,
}

/// Bytes read ahead at once.
const READ_AHEAD: usize = 64 << 10;

impl Db {
    /// Opens `path` and reads its header. The file's length decides the
    /// page count (the caller handles files shorter than their header says).
    pub fn open(path: &Path) -> Result<Db, PageError> {
        let file = File::open(path).map_err(|e| PageError {
            page: 0,
            reason: e.to_string(),
        })?;
        let len = file
            .metadata()
            .map_err(|e| PageError {
                page: 0,
                reason: e.to_string(),
            })?
            .len();
        let mut h = [0u8; 100];
        file.read_exact_at(&mut h, 0).map_err(|e| PageError {
            page: 0,
            reason: format!("the header: {e}"),
        })?;
        if &h[..16] != super::db3::MAGIC {
            return err(0, "not an SQLite 3 database");
        }
        let ps = u16::from_be_bytes([h[16], h[17]]) as usize;
        let page_size = if ps == 1 { 65536 } else { ps };
        if !(page_size.is_power_of_two() && (512..=65536).contains(&page_size)) {
            return err(0, format!("page size {page_size}"));
        }
        let reserved = h[20] as usize;
        let usable = page_size - reserved;
        // SQLite requires at least 480 usable bytes.
        if usable < 480 {
            return err(0, format!("{usable} usable bytes a page"));
        }
        let pages = u32::try_from(len / page_size as u64).unwrap_or(u32::MAX);
        Ok(Db {
            file,
            page_size,
            usable,
            pages,
            ahead: std::cell::RefCell::new((0, Vec::new())),
        })
    }

    /// Whether the header says write-ahead logging (read/write versions 2):
    /// pages may then live in a `-wal` file this reader does not read.
    pub fn wal_mode(path: &Path) -> bool {
        let mut h = [0u8; 20];
        File::open(path)
            .and_then(|f| f.read_exact_at(&mut h, 0))
            .map(|()| h[18] == 2 || h[19] == 2)
            .unwrap_or(true)
    }

    fn read(&self, page: u32, buf: &mut Vec<u8>) -> Result<(), PageError> {
        if page == 0 || page > self.pages {
            return err(
                page,
                format!("a page number outside the file's {} pages", self.pages),
            );
        }
        let ps = self.page_size;
        let mut ahead = self.ahead.borrow_mut();
        let (first, bytes) = &mut *ahead;
        let held = (bytes.len() / ps) as u32;
        if *first == 0 || page < *first || page >= *first + held {
            // The pages from this one on, as many as fit and the file has.
            let n = (READ_AHEAD / ps)
                .max(1)
                .min((self.pages - page + 1) as usize);
            bytes.resize(n * ps, 0);
            self.file
                .read_exact_at(bytes, (page as u64 - 1) * ps as u64)
                .map_err(|e| PageError {
                    page,
                    reason: e.to_string(),
                })?;
            *first = page;
        }
        let at = (page - *first) as usize * ps;
        buf.clear();
        buf.extend_from_slice(&bytes[at..at + ps]);
        Ok(())
    }

    /// Every row of the rowid table rooted at `root`, in rowid order:
    /// `visit(rowid, record)` with the record's whole payload (overflow
    /// pages joined). A payload longer than `limit` is an error. `visit`
    /// returning Err stops the scan with [`Stop::Visit`].
    pub fn scan_table<E>(
        &self,
        root: u32,
        limit: usize,
        mut visit: impl FnMut(i64, &[u8]) -> Result<(), E>,
    ) -> Result<(), Stop<E>> {
        let mut walk = Walk::default();
        let mut payload: Vec<u8> = Vec::new();
        let mut ovfl = Vec::new();
        let u = self.usable;
        walk.open(self, root, (5, 13), "a table")?;
        while let Some(top) = walk.stack.last_mut() {
            let page = top.page;
            if let Some(right) = top.right {
                // Interior: children left to right, then the right-most.
                let child = if top.next < top.cells {
                    let off = cell_ptr(&top.buf, top.ptrs, top.cells, top.next, u, page)
                        .map_err(Stop::Page)?;
                    if off + 4 > u {
                        return Err(Stop::Page(PageError {
                            page,
                            reason: format!("cell at {off} runs past the page"),
                        }));
                    }
                    be32(&top.buf[off..off + 4])
                } else if top.next == top.cells {
                    right
                } else {
                    walk.close();
                    continue;
                };
                top.next += 1;
                walk.open(self, child, (5, 13), "a table")?;
                continue;
            }
            if top.next == top.cells {
                walk.close();
                continue;
            }
            let off =
                cell_ptr(&top.buf, top.ptrs, top.cells, top.next, u, page).map_err(Stop::Page)?;
            top.next += 1;
            let b = &top.buf[..u];
            let (p, n1) = varint(b, off).ok_or_else(|| bad_cell(page, off))?;
            let (rowid, n2) = varint(b, off + n1).ok_or_else(|| bad_cell(page, off))?;
            let start = off + n1 + n2;
            if p > limit as u64 {
                return Err(Stop::Page(PageError {
                    page,
                    reason: format!("row {rowid}: a {p}-byte payload, over the {limit}-byte limit"),
                }));
            }
            let p = p as usize;
            let local = local_size(p, u);
            let end = start + local;
            if end > u || (local < p && end + 4 > u) {
                return Err(Stop::Page(bad_cell(page, off)));
            }
            let rowid = rowid as i64;
            if local == p {
                visit(rowid, &b[start..end]).map_err(Stop::Visit)?;
                continue;
            }
            // Spilled: the local part, then the chain of overflow pages.
            payload.clear();
            payload.extend_from_slice(&b[start..end]);
            let mut next = be32(&b[end..end + 4]);
            while payload.len() < p {
                walk.visited += 1;
                if walk.visited > self.pages as u64 {
                    return Err(Stop::Page(PageError {
                        page: next,
                        reason: "more pages visited than the file holds (a cycle)".into(),
                    }));
                }
                self.read(next, &mut ovfl).map_err(Stop::Page)?;
                let take = (p - payload.len()).min(u - 4);
                payload.extend_from_slice(&ovfl[4..4 + take]);
                next = be32(&ovfl[..4]);
            }
            visit(rowid, &payload).map_err(Stop::Visit)?;
        }
        Ok(())
    }

    /// Every entry of the index b-tree rooted at `root`, in index order:
    /// `visit(record)` with each entry's record (an entry that spills to
    /// overflow pages is refused: the small integer keys this is for never
    /// do). Interior pages hold entries too, between their children.
    pub fn scan_index<E>(
        &self,
        root: u32,
        mut visit: impl FnMut(&[u8]) -> Result<(), E>,
    ) -> Result<(), Stop<E>> {
        let u = self.usable;
        // Index pages keep at most X = (U - 12) * 64 / 255 - 23 payload bytes.
        let x = (u - 12) * 64 / 255 - 23;
        let mut walk = Walk::default();
        walk.open(self, root, (2, 10), "an index")?;
        while let Some(top) = walk.stack.last_mut() {
            let page = top.page;
            let interior = top.right.is_some();
            let step = top.next;
            top.next += 1;
            // A leaf visits its cells in order; an interior page alternates
            // child i and cell i's entry, then the right-most child.
            let (child, cell) = if interior {
                if step == 2 * top.cells {
                    (top.right, None)
                } else if step > 2 * top.cells {
                    walk.close();
                    continue;
                } else if step % 2 == 0 {
                    let off = cell_ptr(&top.buf, top.ptrs, top.cells, step / 2, u, page)?;
                    if off + 4 > u {
                        return Err(Stop::Page(bad_cell(page, off)));
                    }
                    (Some(be32(&top.buf[off..off + 4])), None)
                } else {
                    (None, Some(step / 2))
                }
            } else if step < top.cells {
                (None, Some(step))
            } else {
                walk.close();
                continue;
            };
            if let Some(c) = child {
                walk.open(self, c, (2, 10), "an index")?;
                continue;
            }
            let Some(i) = cell else { continue };
            let off = cell_ptr(&top.buf, top.ptrs, top.cells, i, u, page)?;
            let at = if interior { off + 4 } else { off };
            let b = &top.buf[..u];
            let (p, n) = varint(b, at).ok_or_else(|| bad_cell(page, off))?;
            let start = at + n;
            if p > x as u64 {
                return Err(Stop::Page(PageError {
                    page,
                    reason: format!("an index entry of {p} bytes spills to overflow pages"),
                }));
            }
            let end = start + p as usize;
            if end > u {
                return Err(Stop::Page(bad_cell(page, off)));
            }
            visit(&b[start..end]).map_err(Stop::Visit)?;
        }
        Ok(())
    }
}

/// A page of a walk down a b-tree, and where the walk is on it.
struct Level {
    page: u32,
    buf: Vec<u8>,
    /// The next step (a table: child or cell i; an index: 2i visits child
    /// i, 2i + 1 the entry of cell i).
    next: usize,
    cells: usize,
    /// Start of the cell pointer array.
    ptrs: usize,
    /// The right-most child of an interior page.
    right: Option<u32>,
}

/// The pages from a b-tree's root to where a walk is, with the buffers of
/// closed pages kept for reuse and the pages visited counted (capped at the
/// file's page count: a cycle cannot loop).
#[derive(Default)]
struct Walk {
    stack: Vec<Level>,
    spare: Vec<Vec<u8>>,
    visited: u64,
}

impl Walk {
    /// Reads `page` and descends into it; `kinds` (interior, leaf) are the
    /// page types the tree has, `what` names it in errors.
    fn open(&mut self, db: &Db, page: u32, kinds: (u8, u8), what: &str) -> Result<(), PageError> {
        self.visited += 1;
        if self.visited > db.pages as u64 {
            return err(page, "more pages visited than the file holds (a cycle)");
        }
        if self.stack.len() >= MAX_DEPTH {
            return err(page, format!("a tree deeper than {MAX_DEPTH} levels"));
        }
        let mut buf = self.spare.pop().unwrap_or_default();
        db.read(page, &mut buf)?;
        let (cells, ptrs, right) = page_header(page, &buf, db.usable, kinds, what)?;
        self.stack.push(Level {
            page,
            buf,
            next: 0,
            cells,
            ptrs,
            right,
        });
        Ok(())
    }

    /// Leaves the deepest page.
    fn close(&mut self) {
        if let Some(done) = self.stack.pop() {
            self.spare.push(done.buf);
        }
    }
}

/// Why a scan stopped.
#[derive(Debug)]
pub enum Stop<E> {
    /// The file is not what a table b-tree should be.
    Page(PageError),
    /// The visitor said so.
    Visit(E),
}

impl<E> From<PageError> for Stop<E> {
    fn from(p: PageError) -> Self {
        Stop::Page(p)
    }
}

/// A b-tree page's header: (cells, start of the cell pointer array, the
/// right-most child of an interior page). `kinds` are the (interior, leaf)
/// page types expected; `what` names the tree in errors.
fn page_header(
    page: u32,
    buf: &[u8],
    usable: usize,
    kinds: (u8, u8),
    what: &str,
) -> Result<(usize, usize, Option<u32>), PageError> {
    // Page 1 holds the file header first.
    let h = if page == 1 { 100 } else { 0 };
    let (interior, hsize) = match buf[h] {
        k if k == kinds.0 => (true, 12),
        k if k == kinds.1 => (false, 8),
        k => return err(page, format!("page type {k}, not {what} b-tree page")),
    };
    let cells = u16::from_be_bytes([buf[h + 3], buf[h + 4]]) as usize;
    let ptrs = h + hsize;
    if ptrs + 2 * cells > usable {
        return err(page, format!("{cells} cells do not fit"));
    }
    Ok((cells, ptrs, interior.then(|| be32(&buf[h + 8..h + 12]))))
}

fn bad_cell(page: u32, off: usize) -> PageError {
    PageError {
        page,
        reason: format!("a malformed cell at offset {off}"),
    }
}

fn be32(b: &[u8]) -> u32 {
    u32::from_be_bytes([b[0], b[1], b[2], b[3]])
}

/// The `i`-th of `cells` cells' offset, checked to lie in the cell content
/// area (after the pointer array, before the reserved bytes).
fn cell_ptr(
    buf: &[u8],
    ptrs: usize,
    cells: usize,
    i: usize,
    u: usize,
    page: u32,
) -> Result<usize, PageError> {
    let at = ptrs + 2 * i;
    let off = u16::from_be_bytes([buf[at], buf[at + 1]]) as usize;
    if off < ptrs + 2 * cells || off >= u {
        return err(
            page,
            format!("cell {i} points to {off}, outside the cell area"),
        );
    }
    Ok(off)
}

/// The bytes of a `p`-byte payload stored on a table leaf page with `u`
/// usable bytes (the rest spills to overflow pages).
pub fn local_size(p: usize, u: usize) -> usize {
    let x = u - 35;
    if p <= x {
        return p;
    }
    let m = (u - 12) * 32 / 255 - 23;
    let k = m + (p - m) % (u - 4);
    if k <= x {
        k
    } else {
        m
    }
}

/// SQLite's varint at `at`: (value, bytes), at most 9 bytes (the ninth
/// contributes all 8 bits); None past the end.
#[inline]
pub fn varint(b: &[u8], at: usize) -> Option<(u64, usize)> {
    // One byte (values below 128) is the common case.
    let c = *b.get(at)?;
    if c & 0x80 == 0 {
        return Some((c as u64, 1));
    }
    varint_long(b, at)
}

fn varint_long(b: &[u8], at: usize) -> Option<(u64, usize)> {
    let mut v: u64 = 0;
    for i in 0..9 {
        let c = *b.get(at + i)?;
        if i == 8 {
            return Some(((v << 8) | c as u64, 9));
        }
        v = (v << 7) | (c & 0x7f) as u64;
        if c & 0x80 == 0 {
            return Some((v, i + 1));
        }
    }
    None
}

/// One column of a record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value<'a> {
    Null,
    Int(i64),
    Float(f64),
    Blob(&'a [u8]),
    Text(&'a [u8]),
}

/// The first `out.len()` columns of a record; the number decoded (fewer
/// when the record has fewer), or None where it is malformed.
pub fn record<'a>(rec: &'a [u8], out: &mut [Value<'a>]) -> Option<usize> {
    let (hs, n) = varint(rec, 0)?;
    let hs = usize::try_from(hs).ok()?;
    if hs < n || hs > rec.len() {
        return None;
    }
    let (mut h, mut body) = (n, hs);
    let mut k = 0;
    while h < hs && k < out.len() {
        let (st, m) = varint(&rec[..hs], h)?;
        h += m;
        let len = match st {
            0 | 8 | 9 => 0,
            1..=4 => st as usize,
            5 => 6,
            6 | 7 => 8,
            10 | 11 => return None,
            s => usize::try_from((s - 12) / 2).ok()?,
        };
        let v = rec.get(body..body.checked_add(len)?)?;
        body += len;
        out[k] = match st {
            0 => Value::Null,
            8 => Value::Int(0),
            9 => Value::Int(1),
            1..=6 => {
                let mut x: i64 = if v[0] & 0x80 != 0 { -1 } else { 0 };
                for &c in v {
                    x = (x << 8) | c as i64;
                }
                Value::Int(x)
            }
            7 => Value::Float(f64::from_bits(u64::from_be_bytes(v.try_into().ok()?))),
            s if s % 2 == 0 => Value::Blob(v),
            _ => Value::Text(v),
        };
        k += 1;
    }
    Some(k)
}

/// A record of two integers (an index entry on one integer column: the
/// key and the rowid); None for any other record.
#[inline]
pub fn int_int(rec: &[u8]) -> Option<(i64, i64)> {
    // Header: its size (3) and the two serial types, each one byte.
    let (&hs, rest) = rec.split_first()?;
    let (&s1, rest) = rest.split_first()?;
    let (&s2, body) = rest.split_first()?;
    if hs != 3 {
        return None;
    }
    let int = |st: u8, at: &[u8]| -> Option<(i64, usize)> {
        let len = match st {
            1..=4 => st as usize,
            5 => 6,
            6 => 8,
            8 => return Some((0, 0)),
            9 => return Some((1, 0)),
            _ => return None,
        };
        let v = at.get(..len)?;
        let mut x: i64 = if v[0] & 0x80 != 0 { -1 } else { 0 };
        for &c in v {
            x = (x << 8) | c as i64;
        }
        Some((x, len))
    };
    let (a, n) = int(s1, body)?;
    let (b, _) = int(s2, &body[n..])?;
    Some((a, b))
}

/// A row of integer, integer, integer and blob columns after a NULL or
/// integer first column (rosbag2's `messages`: id as the rowid, topic_id,
/// timestamp, data): (second, third, the blob's range in `rec`); None for
/// any other record. The same answer as [`record`], in fewer instructions.
#[inline]
pub fn int_int_int_blob(rec: &[u8]) -> Option<(i64, i64, std::ops::Range<usize>)> {
    let (hs, mut h) = varint(rec, 0)?;
    let hs = usize::try_from(hs).ok()?;
    if hs > rec.len() || hs < h {
        return None;
    }
    let head = &rec[..hs];
    let mut body = hs;
    let int_len = |st: u64| -> Option<usize> {
        match st {
            0..=4 => Some(st as usize),
            5 => Some(6),
            6 => Some(8),
            8 | 9 => Some(0),
            _ => None,
        }
    };
    let int_at = |st: u64, at: usize| -> Option<i64> {
        Some(match st {
            8 => 0,
            9 => 1,
            _ => {
                let v = rec.get(at..at + int_len(st)?)?;
                let mut x: i64 = if v.first()? & 0x80 != 0 { -1 } else { 0 };
                for &c in v {
                    x = (x << 8) | c as i64;
                }
                x
            }
        })
    };
    // The first column: NULL (the rowid alias) or an integer, skipped.
    let (st, m) = varint(head, h)?;
    h += m;
    body += int_len(st)?;
    let (st1, m) = varint(head, h)?;
    h += m;
    if st1 == 0 {
        return None;
    }
    let a = int_at(st1, body)?;
    body += int_len(st1)?;
    let (st2, m) = varint(head, h)?;
    h += m;
    if st2 == 0 {
        return None;
    }
    let b = int_at(st2, body)?;
    body += int_len(st2)?;
    let (st3, _) = varint(head, h)?;
    if st3 < 12 || st3 % 2 != 0 {
        return None;
    }
    let len = usize::try_from((st3 - 12) / 2).ok()?;
    let end = body.checked_add(len)?;
    if end > rec.len() {
        return None;
    }
    Some((a, b, body..end))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rusqlite::Connection;

    #[test]
    fn varints_by_hand() {
        assert_eq!(varint(&[0x05], 0), Some((5, 1)));
        assert_eq!(varint(&[0x81, 0x00], 0), Some((128, 2)));
        assert_eq!(varint(&[0x81, 0x80, 0x01], 0), Some(((1 << 14) + 1, 3)));
        assert_eq!(varint(&[0xff; 9], 0), Some((u64::MAX, 9)));
        assert_eq!(varint(&[0x81], 0), None);
    }

    #[test]
    fn local_sizes_follow_the_file_format() {
        // 4096-byte pages: up to 4061 bytes stay on the page.
        assert_eq!(local_size(4061, 4096), 4061);
        // Beyond: M = (4084 * 32 / 255) - 23 = 489, K = M + (P - M) % 4092,
        // stored K bytes if K <= 4061, else M.
        assert_eq!(local_size(4062, 4096), 489); // K = 4062
        assert_eq!(local_size(8000, 4096), 489 + 3419); // K = 3908
        assert_eq!(local_size(10_000, 4096), 489 + 1327); // K = 1816
    }

    /// Rows of every size (on the page, spilled over one and several
    /// overflow pages), over many pages and two interior levels, read back
    /// exactly as SQLite returns them; corrupt pages give errors, never a
    /// panic.
    #[test]
    fn the_scan_matches_sqlite_and_survives_flips() {
        let d = tempfile::tempdir().expect("tmp");
        let p = d.path().join("t.db3");
        let c = Connection::open(&p).expect("create");
        c.execute_batch(
            "PRAGMA page_size = 1024; CREATE TABLE messages (id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL, timestamp INTEGER NOT NULL, data BLOB NOT NULL);",
        )
        .expect("schema");
        let mut want = Vec::new();
        {
            let mut st = c
                .prepare("INSERT INTO messages VALUES (?1, ?2, ?3, ?4)")
                .expect("prep");
            let mut x: u64 = 7;
            for id in 1..=3000i64 {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let len = match id % 50 {
                    0 => 5000,
                    1 => 1200,
                    _ => (x >> 40) as usize % 90,
                };
                let blob: Vec<u8> = (0..len).map(|i| (x >> (i % 56)) as u8).collect();
                let ts = -(1i64 << 40) + id * 33_000_000 + (x >> 60) as i64;
                st.execute(rusqlite::params![id * 3, id % 4 - 1, ts, blob])
                    .expect("insert");
                want.push((id * 3, id % 4 - 1, ts, blob));
            }
        }
        let root: u32 = c
            .query_row(
                "SELECT rootpage FROM sqlite_master WHERE name = 'messages'",
                [],
                |r| r.get(0),
            )
            .expect("root");
        drop(c);
        type Rows = Vec<(i64, i64, i64, Vec<u8>)>;
        let read = |path: &Path| -> Result<Rows, String> {
            let db = Db::open(path).map_err(|e| e.to_string())?;
            let mut got = Vec::new();
            db.scan_table(root, 1 << 20, |rowid, rec| {
                let mut v = [Value::Null; 4];
                let n = record(rec, &mut v);
                // The specialised parser agrees with the general one.
                let fast = int_int_int_blob(rec);
                let general = match (n, v) {
                    (
                        Some(4),
                        [Value::Null | Value::Int(_), Value::Int(t), Value::Int(s), Value::Blob(b)],
                    ) => {
                        let at = b.as_ptr() as usize - rec.as_ptr() as usize;
                        Some((t, s, at..at + b.len()))
                    }
                    _ => None,
                };
                if fast != general {
                    return Err(format!("row {rowid}: {fast:?} vs {general:?}"));
                }
                if n != Some(4) {
                    return Err(format!("row {rowid}: not 4 columns"));
                }
                match v {
                    [Value::Null, Value::Int(t), Value::Int(s), Value::Blob(b)] => {
                        got.push((rowid, t, s, b.to_vec()));
                        Ok(())
                    }
                    other => Err(format!("{other:?}")),
                }
            })
            .map_err(|e| match e {
                Stop::Page(p) => p.to_string(),
                Stop::Visit(v) => v,
            })?;
            Ok(got)
        };
        assert_eq!(read(&p).expect("reads"), want);
        // A payload over the limit is refused by name.
        let db = Db::open(&p).expect("open");
        let e = db.scan_table::<()>(root, 4000, |_, _| Ok(()));
        assert!(
            matches!(e, Err(Stop::Page(ref pe)) if pe.reason.contains("over the 4000-byte limit")),
            "{e:?}"
        );
        // Flipped bytes anywhere: an error or a (different) result, never a panic.
        let bytes = std::fs::read(&p).expect("bytes");
        let q = d.path().join("f.db3");
        let mut x: u64 = 99;
        for _ in 0..400 {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let mut b = bytes.clone();
            let at = 100 + (x >> 33) as usize % (b.len() - 100);
            b[at] ^= 1 << ((x >> 20) % 8);
            std::fs::write(&q, &b).expect("w");
            let _ = read(&q);
        }
    }
}
