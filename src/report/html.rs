//! The report page's markup and tables, safe for untrusted text: every
//! string that reaches the page or a CSV table goes through one of these.
//!
//! - [`escape`]: text and attribute values (`& < > " '`).
//! - [`Ids`]: element ids and file names from names: a safe slug
//!   ([`slug`]) plus a counter when two names share a slug, so an id is
//!   never markup and never repeats.
//! - [`csp_meta`]: a Content-Security-Policy that allows no resource from
//!   outside the page and only the page's own inline script, by its SHA-256.
//! - [`csv_cell`]: a CSV cell that a spreadsheet will not run as a formula:
//!   text starting with `= + - @`, a tab or a carriage return gets a leading
//!   `'`; numbers (negative ones included) are left as they are.

use sha2::{Digest, Sha256};
use std::collections::{BTreeMap, BTreeSet};

/// Escapes `& < > " '` for HTML text and attribute values.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            // NUL is a parse error in HTML; show it as the replacement character.
            '\0' => out.push('\u{fffd}'),
            c => out.push(c),
        }
    }
    out
}

/// A name reduced to `[A-Za-z0-9_-]`, other characters as `_`, at most 64
/// characters; `x` when nothing is left. Names already in that set are
/// unchanged.
pub fn slug(name: &str) -> String {
    let s: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .take(64)
        .collect();
    if s.is_empty() {
        "x".into()
    } else {
        s
    }
}

/// Unique ids (and file stems) for a page: the same name always gets the
/// same id; two names with one slug get `slug`, `slug-2`, `slug-3`, ...
#[derive(Debug, Clone, Default)]
pub struct Ids {
    by_name: BTreeMap<String, String>,
    taken: BTreeSet<String>,
}

impl Ids {
    /// An empty set.
    pub fn new() -> Self {
        Self::default()
    }

    /// The id of `name`.
    pub fn id(&mut self, name: &str) -> String {
        if let Some(id) = self.by_name.get(name) {
            return id.clone();
        }
        let base = slug(name);
        let mut id = base.clone();
        let mut n = 1;
        while self.taken.contains(&id) {
            n += 1;
            id = format!("{base}-{n}");
        }
        self.taken.insert(id.clone());
        self.by_name.insert(name.to_owned(), id.clone());
        id
    }
}

/// Standard base64 (RFC 4648, with padding).
pub fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for ch in bytes.chunks(3) {
        let b = [ch[0], *ch.get(1).unwrap_or(&0), *ch.get(2).unwrap_or(&0)];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for (i, shift) in [18u32, 12, 6, 0].into_iter().enumerate() {
            if i <= ch.len() {
                out.push(A[((n >> shift) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// The `<meta>` Content-Security-Policy for a self-contained page whose
/// only script is `script` (the exact text between `<script>` and
/// `</script>`): no network, no plugins, inline styles allowed (the page's
/// `<style>` and plotters' SVG attributes), that one script by hash.
pub fn csp_meta(script: &str) -> String {
    let hash = base64(&Sha256::digest(script.as_bytes()));
    format!(
        "<meta http-equiv=\"Content-Security-Policy\" content=\"default-src 'none'; \
         img-src data:; style-src 'unsafe-inline'; script-src 'sha256-{hash}'; \
         base-uri 'none'; form-action 'none'\">"
    )
}

/// Whether a cell is a number (the same rule that makes a report column
/// Float64 in Parquet): then it is never a formula, whatever its sign.
fn is_number(s: &str) -> bool {
    s.parse::<f64>().is_ok()
}

/// One CSV cell: neutralised against formula injection, then quoted when it
/// holds a comma, a quote or a line break.
pub fn csv_cell(s: &str) -> String {
    let risky = s.starts_with(['=', '+', '-', '@', '\t', '\r']) && !is_number(s);
    let s = if risky { format!("'{s}") } else { s.to_owned() };
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn escapes_markup_and_quotes() {
        assert_eq!(
            escape("A\" onmouseover=\"alert(1)"),
            "A&quot; onmouseover=&quot;alert(1)"
        );
        assert_eq!(escape("<b>'&'</b>"), "&lt;b&gt;&#39;&amp;&#39;&lt;/b&gt;");
    }

    #[test]
    fn slugs_and_ids() {
        assert_eq!(slug("abnormality_A"), "abnormality_A");
        assert_eq!(slug("A\" onmouseover=\"x"), "A__onmouseover__x");
        assert_eq!(slug(""), "x");
        assert_eq!(slug("../../x"), "______x");
        let mut ids = Ids::new();
        assert_eq!(ids.id("a b"), "a_b");
        assert_eq!(ids.id("a_b"), "a_b-2");
        assert_eq!(ids.id("a b"), "a_b");
        assert_eq!(ids.id("a/b"), "a_b-3");
    }

    #[test]
    fn base64_known_answers() {
        // RFC 4648 test vectors.
        for (i, o) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(i.as_bytes()), o);
        }
        // SHA-256 of "" as CSP hashes write it.
        assert!(csp_meta("").contains("'sha256-47DEQpj8HBSa+/TImW+5JCeuQeRkm5NMpJWZG3hSuFU='"));
    }

    #[test]
    fn formula_cells() {
        assert_eq!(csv_cell("=1+2"), "'=1+2");
        assert_eq!(csv_cell("+cmd"), "'+cmd");
        assert_eq!(csv_cell("@SUM(A1)"), "'@SUM(A1)");
        assert_eq!(csv_cell("-x"), "'-x");
        assert_eq!(csv_cell("\tx"), "'\tx");
        assert_eq!(
            csv_cell("=HYPERLINK(\"a\",\"b\")"),
            "\"'=HYPERLINK(\"\"a\"\",\"\"b\"\")\""
        );
        assert_eq!(csv_cell("-0.1024"), "-0.1024");
        assert_eq!(csv_cell("-3e-5"), "-3e-5");
        assert_eq!(csv_cell("+1"), "+1");
        assert_eq!(csv_cell("A"), "A");
        assert_eq!(csv_cell(""), "");
        assert_eq!(csv_cell("a,b"), "\"a,b\"");
        // Non-finite numbers stay numbers, as in the Parquet tables.
        assert_eq!(csv_cell("-inf"), "-inf");
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(4000))]

        #[test]
        fn escaped_text_has_no_markup(s in any::<String>()) {
            let e = escape(&s);
            prop_assert!(!e.contains(['<', '>', '"', '\'', '\0']));
            // Every `&` starts one of the five entities.
            for (i, _) in e.match_indices('&') {
                let rest = &e[i..];
                prop_assert!(["&amp;", "&lt;", "&gt;", "&quot;", "&#39;"].iter().any(|x| rest.starts_with(x)));
            }
        }

        #[test]
        fn ids_are_safe_and_unique(names in proptest::collection::vec(any::<String>(), 1..20)) {
            let mut ids = Ids::new();
            let mut seen = std::collections::BTreeMap::new();
            for n in &names {
                let id = ids.id(n);
                prop_assert!(!id.is_empty());
                prop_assert!(id.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-'));
                if let Some(prev) = seen.insert(id.clone(), n.clone()) {
                    prop_assert_eq!(&prev, n, "two names share id {}", id);
                }
            }
        }

        #[test]
        fn no_cell_starts_a_formula(s in any::<String>()) {
            let c = csv_cell(&s);
            let inner = c.strip_prefix('"').unwrap_or(&c);
            let number = is_number(&s);
            prop_assert!(number || !inner.starts_with(['=', '+', '-', '@', '\t', '\r']));
        }
    }
}
