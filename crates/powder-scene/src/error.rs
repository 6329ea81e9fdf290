//! Scene errors: one line that names the file, line, column, key, what was found and what
//! was expected, e.g.
//! `scenes/x.toml:3:13: domain.cell_size = -0.01: must be > 0 (a cell side in metres)`.

use std::fmt;
use std::io;

/// Why a scene could not be used.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The file could not be read at all.
    #[error("{file}: cannot read the scene file: {source}")]
    Read {
        file: String,
        #[source]
        source: io::Error,
    },
    /// The text is not a valid scene; `Display` is one line.
    #[error("{0}")]
    Invalid(Box<Invalid>),
}

/// A located problem in the scene text.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Invalid {
    pub file: String,
    /// 1-based.
    pub line: usize,
    /// 1-based, in characters.
    pub column: usize,
    /// Dotted key path (`body[1].shape.radius`); empty for a syntax error.
    pub key: String,
    /// The offending text or value, when there is one.
    pub found: Option<String>,
    /// What is wrong and what is allowed.
    pub message: String,
}

impl fmt::Display for Invalid {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}:{}: ", self.file, self.line, self.column)?;
        match (&self.key[..], &self.found) {
            ("", _) => {}
            (k, Some(v)) => write!(f, "{k} = {v}: ")?,
            (k, None) => write!(f, "{k}: ")?,
        }
        write!(f, "{}", self.message)
    }
}

impl SceneError {
    /// The located details, unless the file could not be read.
    pub fn invalid(&self) -> Option<&Invalid> {
        match self {
            SceneError::Invalid(i) => Some(i),
            SceneError::Read { .. } => None,
        }
    }

    pub fn line(&self) -> Option<usize> {
        self.invalid().map(|i| i.line)
    }

    pub fn key(&self) -> Option<&str> {
        self.invalid().map(|i| &i.key[..])
    }
}

/// Collapses whitespace (newlines included) so that a message stays on one line.
pub(crate) fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// Shortens found text to something readable in one line.
pub(crate) fn excerpt(s: &str) -> String {
    let s = one_line(s);
    if s.chars().count() > 60 {
        let head: String = s.chars().take(57).collect();
        format!("{head}...")
    } else {
        s
    }
}

/// Edit distance with adjacent transpositions (optimal string alignment), over
/// characters, case-insensitive: `fsp` is one edit from `fps`.
fn distance(a: &str, b: &str) -> usize {
    let a: Vec<char> = a.to_lowercase().chars().collect();
    let b: Vec<char> = b.to_lowercase().chars().collect();
    let w = b.len() + 1;
    let mut d = vec![0usize; (a.len() + 1) * w];
    for i in 0..=a.len() {
        for j in 0..=b.len() {
            d[i * w + j] = if i == 0 || j == 0 {
                i + j
            } else {
                let cost = usize::from(a[i - 1] != b[j - 1]);
                let mut v = (d[(i - 1) * w + j] + 1)
                    .min(d[i * w + j - 1] + 1)
                    .min(d[(i - 1) * w + j - 1] + cost);
                if i > 1 && j > 1 && a[i - 1] == b[j - 2] && a[i - 2] == b[j - 1] {
                    v = v.min(d[(i - 2) * w + j - 2] + 1);
                }
                v
            };
        }
    }
    d[a.len() * w + b.len()]
}

/// The closest of `candidates` to `word`, if it is close enough to be a typo.
pub(crate) fn closest<'a>(word: &str, candidates: &[&'a str]) -> Option<&'a str> {
    let limit = (word.chars().count() / 3).max(1);
    candidates
        .iter()
        .map(|c| (distance(word, c), *c))
        .filter(|(d, _)| *d <= limit)
        .min_by_key(|(d, _)| *d)
        .map(|(_, c)| c)
}

/// " did you mean `x`?" or nothing.
pub(crate) fn did_you_mean(word: &str, candidates: &[&str], quote: &str) -> String {
    match closest(word, candidates) {
        Some(c) => format!("; did you mean {quote}{c}{quote}?"),
        None => String::new(),
    }
}

/// A serde error message from the TOML deserializer, rewritten for a user.
pub(crate) struct Translated {
    /// A key the message names that the span does not (a missing field).
    pub extra_key: Option<String>,
    pub message: String,
}

/// Rewrites serde's stock messages (`unknown field`, `invalid type`, `missing field`, ...)
/// into "what was expected, what was found", with suggestions for close names.
pub(crate) fn translate(msg: &str, last_key: Option<&str>) -> Translated {
    let msg = one_line(msg);
    let plain = |m: String| Translated {
        extra_key: None,
        message: m,
    };
    if let Some(rest) = msg.strip_prefix("unknown field ") {
        let (word, expected) = split_name(rest);
        let list = expected_list(expected);
        let mut t = plain(format!(
            "unknown key{}{}",
            did_you_mean(&word, &list, "`"),
            allowed(&list, "`", "keys here")
        ));
        if last_key != Some(&word[..]) {
            t.extra_key = Some(word);
        }
        return t;
    }
    if let Some(rest) = msg.strip_prefix("unknown variant ") {
        let (word, expected) = split_name(rest);
        let list = expected_list(expected);
        return plain(format!(
            "unknown value{}{}",
            did_you_mean(&word, &list, "\""),
            allowed(&list, "\"", "allowed")
        ));
    }
    if let Some(rest) = msg.strip_prefix("missing field ") {
        let (word, _) = split_name(rest);
        return Translated {
            extra_key: Some(word),
            message: "missing key (it has no default)".into(),
        };
    }
    if let Some(rest) = msg.strip_prefix("invalid type: ") {
        if let Some((found, expected)) = rest.split_once(", expected ") {
            return plain(format!(
                "expected {}, found {}",
                expected_name(expected),
                found_name(found)
            ));
        }
    }
    if let Some(rest) = msg.strip_prefix("invalid value: ") {
        if let Some((found, expected)) = rest.split_once(", expected ") {
            // The value itself is shown before the message; its type word adds nothing.
            let _ = found;
            return plain(format!("expected {}", expected_name(expected)));
        }
    }
    if let Some(rest) = msg.strip_prefix("invalid length ") {
        if let Some((n, expected)) = rest.split_once(", expected ") {
            return plain(format!(
                "expected {}, found {n} entries",
                expected_name(expected)
            ));
        }
    }
    plain(msg)
}

/// "`word`, expected ..." -> ("word", "expected ...").
fn split_name(rest: &str) -> (String, &str) {
    let rest = rest.trim_start_matches('`');
    match rest.split_once('`') {
        Some((word, tail)) => (word.to_owned(), tail.trim_start_matches(", ")),
        None => (rest.to_owned(), ""),
    }
}

/// serde's "expected one of `a`, `b`" / "expected `a` or `b`" / "expected `a`" -> names.
fn expected_list(s: &str) -> Vec<&str> {
    s.split('`')
        .skip(1)
        .step_by(2)
        .filter(|w| !w.is_empty())
        .collect()
}

fn allowed(list: &[&str], quote: &str, what: &str) -> String {
    if list.is_empty() {
        return String::new();
    }
    let names: Vec<String> = list.iter().map(|w| format!("{quote}{w}{quote}")).collect();
    format!(" ({what}: {})", names.join(", "))
}

fn expected_name(e: &str) -> String {
    let e = e.trim();
    match e {
        "f32" | "f64" => "a number".into(),
        "u8" | "u16" | "u32" | "u64" | "usize" => "a whole number >= 0".into(),
        "i8" | "i16" | "i32" | "i64" | "isize" => "a whole number".into(),
        "a sequence" => "an array".into(),
        "a borrowed string" => "a string".into(),
        _ if e.starts_with("struct ") || e.starts_with("a map") => "a table".into(),
        _ if e.starts_with("an array of length ") => {
            format!("an array of {} entries", &e["an array of length ".len()..])
        }
        _ => e.replace('`', ""),
    }
}

fn found_name(f: &str) -> &'static str {
    let f = f.trim();
    if f.starts_with("string") {
        "a string"
    } else if f.starts_with("integer") {
        "an integer"
    } else if f.starts_with("floating point") {
        "a number"
    } else if f.starts_with("boolean") {
        "a boolean"
    } else if f.starts_with("sequence") {
        "an array"
    } else if f.starts_with("map") {
        "a table"
    } else {
        "something else"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn suggestions_are_close_names_only() {
        let keys = ["resolution", "cell_size", "open"];
        assert_eq!(closest("resolutoin", &keys), Some("resolution"));
        assert_eq!(closest("cellsize", &keys), Some("cell_size"));
        assert_eq!(closest("Open", &keys), Some("open"));
        assert_eq!(closest("gravity", &keys), None);
        assert_eq!(closest("fsp", &["fps", "frames", "cfl"]), Some("fps"));
    }

    #[test]
    fn serde_messages_are_rewritten() {
        let t = translate(
            "unknown field `resolutoin`, expected one of `resolution`, `cell_size`, `open`",
            Some("resolutoin"),
        );
        assert!(t.extra_key.is_none());
        assert!(
            t.message.contains("did you mean `resolution`?"),
            "{}",
            t.message
        );
        let t = translate("missing field `shape`", None);
        assert_eq!(t.extra_key.as_deref(), Some("shape"));
        let t = translate("invalid type: string \"a\", expected f64", None);
        assert_eq!(t.message, "expected a number, found a string");
        let t = translate(
            "unknown variant `flp`, expected one of `apic`, `flip`, `pic`",
            None,
        );
        assert!(
            t.message.contains("did you mean \"flip\"?"),
            "{}",
            t.message
        );
    }
}
