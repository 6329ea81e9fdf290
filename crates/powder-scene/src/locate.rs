//! Where a key is in the scene text: dotted key paths to byte spans and back.
//!
//! serde errors from `toml_edit` carry a byte span but no usable key path (array indices
//! are lost); validation errors know the key path but not the span. Both are mapped
//! through the span-keeping `ImDocument` of the same text.

use std::fmt;
use std::ops::Range;
use toml_edit::{Item, TableLike, Value};

/// One step of a key path: a table key or an array index.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Seg {
    Key(String),
    Index(usize),
}

/// A dotted key path such as `body[1].shape.radius`.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct KeyPath(pub Vec<Seg>);

impl KeyPath {
    pub fn root() -> Self {
        Self(Vec::new())
    }

    pub fn key(&self, k: &str) -> Self {
        let mut p = self.clone();
        p.0.push(Seg::Key(k.to_owned()));
        p
    }

    pub fn index(&self, i: usize) -> Self {
        let mut p = self.clone();
        p.0.push(Seg::Index(i));
        p
    }

    pub fn last_key(&self) -> Option<&str> {
        match self.0.last() {
            Some(Seg::Key(k)) => Some(k),
            _ => None,
        }
    }

    pub fn is_root(&self) -> bool {
        self.0.is_empty()
    }
}

impl fmt::Display for KeyPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (n, s) in self.0.iter().enumerate() {
            match s {
                Seg::Key(k) if n == 0 => write!(f, "{k}")?,
                Seg::Key(k) => write!(f, ".{k}")?,
                Seg::Index(i) => write!(f, "[{i}]")?,
            }
        }
        Ok(())
    }
}

/// The span of the item at `path`, and whether the whole path was found. When it was not
/// (a missing key, a default), the span is that of the deepest ancestor present.
pub fn span_of(root: &dyn TableLike, path: &KeyPath) -> (Option<Range<usize>>, bool) {
    enum Node<'a> {
        Table(&'a dyn TableLike),
        Value(&'a Value),
        Tables(&'a toml_edit::ArrayOfTables),
        Leaf,
    }
    let mut node = Node::Table(root);
    let mut span = None;
    for seg in &path.0 {
        let next = match (seg, node) {
            (Seg::Key(k), Node::Table(t)) => t.get_key_value(k).map(|(key, item)| {
                let s = item.span().or_else(|| key.span());
                let n = match item {
                    Item::Value(v) => Node::Value(v),
                    Item::Table(t) => Node::Table(t),
                    Item::ArrayOfTables(a) => Node::Tables(a),
                    Item::None => Node::Leaf,
                };
                (s, n)
            }),
            (Seg::Key(k), Node::Value(Value::InlineTable(t))) => {
                t.get_key_value(k).map(|(key, item)| {
                    let s = item.span().or_else(|| key.span());
                    let n = match item {
                        Item::Value(v) => Node::Value(v),
                        _ => Node::Leaf,
                    };
                    (s, n)
                })
            }
            (Seg::Index(i), Node::Value(Value::Array(a))) => {
                a.get(*i).map(|v| (v.span(), Node::Value(v)))
            }
            (Seg::Index(i), Node::Tables(a)) => a
                .get(*i)
                .map(|t| (t.span(), Node::Table(t as &dyn TableLike))),
            _ => None,
        };
        match next {
            Some((s, n)) => {
                span = s.or(span);
                node = n;
            }
            None => return (span, false),
        }
    }
    (span, true)
}

/// The key path of the innermost key or value whose span holds byte `offset`.
pub fn path_at(root: &dyn TableLike, offset: usize) -> KeyPath {
    search_table(root, offset, &KeyPath::root()).unwrap_or_default()
}

fn holds(span: Option<Range<usize>>, offset: usize) -> bool {
    span.is_some_and(|s| s.start <= offset && offset < s.end.max(s.start + 1))
}

fn search_table(t: &dyn TableLike, offset: usize, path: &KeyPath) -> Option<KeyPath> {
    for (name, _) in t.iter() {
        let Some((key, item)) = t.get_key_value(name) else {
            continue;
        };
        let p = path.key(name);
        if holds(key.span(), offset) {
            return Some(p);
        }
        match item {
            Item::Value(v) => {
                if holds(v.span(), offset) {
                    return Some(search_value(v, offset, p));
                }
            }
            // A table's keys may lie outside its span (`[a.b]` after `[a]`), and a key
            // inside it is a better answer than the table: look inside first.
            Item::Table(t) => {
                if let Some(q) = search_table(t, offset, &p) {
                    return Some(q);
                }
                if holds(t.span(), offset) {
                    return Some(p);
                }
            }
            Item::ArrayOfTables(a) => {
                for (i, t) in a.iter().enumerate() {
                    let pi = p.index(i);
                    if let Some(q) = search_table(t, offset, &pi) {
                        return Some(q);
                    }
                    if holds(t.span(), offset) {
                        return Some(pi);
                    }
                }
            }
            Item::None => {}
        }
    }
    None
}

fn search_value(v: &Value, offset: usize, path: KeyPath) -> KeyPath {
    match v {
        Value::Array(a) => {
            for (i, e) in a.iter().enumerate() {
                if holds(e.span(), offset) {
                    return search_value(e, offset, path.index(i));
                }
            }
            path
        }
        Value::InlineTable(t) => search_table(t, offset, &path).unwrap_or(path),
        _ => path,
    }
}

/// 1-based line and column (in characters) of byte `offset` in `src`.
pub fn line_col(src: &str, offset: usize) -> (usize, usize) {
    let mut off = offset.min(src.len());
    while !src.is_char_boundary(off) {
        off -= 1;
    }
    let before = &src[..off];
    let line = before.matches('\n').count() + 1;
    let start = before.rfind('\n').map_or(0, |i| i + 1);
    let col = before[start..].chars().count() + 1;
    (line, col)
}
