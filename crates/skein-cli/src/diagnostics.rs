//! Turning scenario problems into messages a person can act on:
//! `FILE:LINE:COL: key.path: what is wrong: expected …, found …`, followed by the source line.
//!
//! The library reports semantic problems by key path ([`skein::scenario::KeyPath`]); this module
//! finds that path in the TOML document (parsed again with `toml_edit`, which keeps spans) to get
//! the line and column. Deserialization errors come with the key path serde was at
//! (`serde_path_to_error`) and `toml`'s span; this module narrows them to the key or value the
//! message is about and rewrites serde's wording ("invalid type: integer `3`, expected a
//! string") into the same expected/found form, adding "did you mean" for unknown keys.

use skein::scenario::{did_you_mean, Diagnostic, KeyPath, PathSeg, Severity};
use std::fmt;
use std::ops::Range;
use toml_edit::{ArrayOfTables, ImDocument, Item, Table, Value};

/// A diagnostic placed in a file.
#[derive(Debug, Clone, PartialEq)]
pub struct Located {
    /// Error or warning.
    pub severity: Severity,
    /// The file (or `<built-in NAME>`, or a command-line option).
    pub origin: String,
    /// 1-based line and column (in characters), when known.
    pub line_col: Option<(usize, usize)>,
    /// The key path, printed as in the file (`phases[1].start_s`).
    pub path: String,
    /// What is wrong, with expected/found and help.
    pub detail: String,
    /// The source line and a caret line under the span, when known.
    pub snippet: Option<String>,
}

impl Located {
    /// `FILE:LINE:COL: path: detail` (the first line of the message).
    pub fn headline(&self) -> String {
        let at = match self.line_col {
            Some((l, c)) => format!("{}:{l}:{c}", self.origin),
            None => self.origin.clone(),
        };
        if self.path.is_empty() {
            format!("{at}: {}", self.detail)
        } else {
            format!("{at}: {}: {}", self.path, self.detail)
        }
    }
}

impl fmt::Display for Located {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.headline())?;
        if let Some(s) = &self.snippet {
            write!(f, "\n{s}")?;
        }
        Ok(())
    }
}

/// A node of a parsed document.
#[derive(Clone, Copy)]
enum Node<'a> {
    Item(&'a Item),
    Table(&'a Table),
    Aot(&'a ArrayOfTables),
    Value(&'a Value),
}

impl<'a> Node<'a> {
    fn normalise(self) -> Node<'a> {
        match self {
            Node::Item(Item::Table(t)) => Node::Table(t),
            Node::Item(Item::ArrayOfTables(a)) => Node::Aot(a),
            Node::Item(Item::Value(v)) => Node::Value(v),
            other => other,
        }
    }

    fn span(self) -> Option<Range<usize>> {
        match self.normalise() {
            Node::Item(i) => i.span(),
            Node::Table(t) => t.span(),
            Node::Aot(a) => a.span(),
            Node::Value(v) => v.span(),
        }
    }

    /// Child by path segment, with the key's own span.
    fn child(self, seg: &PathSeg) -> Option<(Node<'a>, Option<Range<usize>>)> {
        match (self.normalise(), seg) {
            (Node::Table(t), PathSeg::Key(k)) => t.get_key_value(k).map(|(key, it)| (Node::Item(it), key.span())),
            (Node::Value(Value::InlineTable(t)), PathSeg::Key(k)) => {
                t.get_key_value(k).map(|(key, it)| (Node::Item(it), key.span()))
            }
            (Node::Aot(a), PathSeg::Index(i)) => a.get(*i).map(|t| (Node::Table(t), None)),
            (Node::Value(Value::Array(a)), PathSeg::Index(i)) => a.get(*i).map(|v| (Node::Value(v), None)),
            _ => None,
        }
    }

    /// Children with their path segments and key spans.
    fn children(self) -> Vec<(PathSeg, Option<Range<usize>>, Node<'a>)> {
        match self.normalise() {
            Node::Table(t) => t
                .iter()
                .map(|(k, it)| (PathSeg::Key(k.to_string()), t.key(k).and_then(|k| k.span()), Node::Item(it)))
                .collect(),
            Node::Value(Value::InlineTable(t)) => t
                .iter()
                .map(|(k, v)| (PathSeg::Key(k.to_string()), t.key(k).and_then(|k| k.span()), Node::Value(v)))
                .collect(),
            Node::Aot(a) => a.iter().enumerate().map(|(i, t)| (PathSeg::Index(i), None, Node::Table(t))).collect(),
            Node::Value(Value::Array(a)) => {
                a.iter().enumerate().map(|(i, v)| (PathSeg::Index(i), None, Node::Value(v))).collect()
            }
            _ => Vec::new(),
        }
    }

    /// Whether this node (or, for implicit tables without a span, one of its children) covers
    /// `offset`.
    fn covers(self, key_span: &Option<Range<usize>>, offset: usize, depth: usize) -> bool {
        if key_span.as_ref().is_some_and(|s| s.contains(&offset)) {
            return true;
        }
        match self.span() {
            Some(s) => s.contains(&offset),
            None if depth < 32 => self.children().into_iter().any(|(_, ks, c)| c.covers(&ks, offset, depth + 1)),
            None => false,
        }
    }

    /// A scalar rendered for comparison with serde's "found" text.
    fn scalar(self) -> Option<String> {
        match self.normalise() {
            Node::Value(Value::String(s)) => Some(format!("string {:?}", s.value())),
            Node::Value(Value::Integer(i)) => Some(format!("integer `{}`", i.value())),
            Node::Value(Value::Float(f)) => Some(format!("floating point `{}`", f.value())),
            Node::Value(Value::Boolean(b)) => Some(format!("boolean `{}`", b.value())),
            _ => None,
        }
    }
}

/// A source text with its parsed document, for locating key paths and spans.
pub struct SourceMap<'a> {
    text: &'a str,
    doc: Option<ImDocument<&'a str>>,
}

impl<'a> SourceMap<'a> {
    /// Parses `text` (a document that does not parse simply has no key paths).
    pub fn new(text: &'a str) -> Self {
        Self { text, doc: ImDocument::parse(text).ok() }
    }

    fn root(&self) -> Option<Node<'_>> {
        self.doc.as_ref().map(|d| Node::Table(d.as_table()))
    }

    /// The span of `path` in the document: the value where it exists, else the deepest
    /// existing ancestor (a table header or key), or `None` when nothing matches.
    pub fn locate(&self, path: &KeyPath) -> Option<Range<usize>> {
        let mut node = self.root()?;
        let mut best: Option<Range<usize>> = None;
        for seg in path.segments() {
            let Some((child, key_span)) = node.child(seg) else { break };
            // A leaf value: point at the value; a table: at its header or key.
            let here = match child.normalise() {
                Node::Value(Value::InlineTable(_)) | Node::Value(Value::Array(_)) => key_span.clone().or(child.span()),
                Node::Value(_) => child.span().or(key_span.clone()),
                _ => key_span.clone().or(child.span()),
            };
            if here.is_some() {
                best = here;
            }
            node = child;
        }
        if let (Some(b), Some(PathSeg::Index(_))) = (&best, path.segments().last()) {
            // An array element that is itself an array or table: point at the element.
            if let Some(s) = self.node_at(path).and_then(|n| n.span()) {
                if s.start >= b.start {
                    return Some(s);
                }
            }
        }
        best
    }

    /// The span of the key that ends `path` (for messages about the key itself).
    fn locate_key(&self, path: &KeyPath) -> Option<Range<usize>> {
        let (last, parent) = path.segments().split_last()?;
        let mut node = self.root()?;
        for seg in parent {
            node = node.child(seg)?.0;
        }
        node.child(last)?.1
    }

    fn node_at(&self, path: &KeyPath) -> Option<Node<'_>> {
        let mut node = self.root()?;
        for seg in path.segments() {
            node = node.child(seg)?.0;
        }
        Some(node)
    }

    /// The deepest key path whose node covers byte `offset`.
    pub fn path_at(&self, offset: usize) -> KeyPath {
        self.root().map_or_else(KeyPath::root, |n| descend(n, KeyPath::root(), offset).0)
    }

    /// The deepest key path under `at` whose node covers byte `offset`, or `None` when `at`'s
    /// node does not cover it. Starting at `at` also finds sub-tables whose header is outside
    /// their parent's span (`[phases.shape]` after `[[phases]]`).
    fn path_within(&self, at: &KeyPath, offset: usize) -> Option<KeyPath> {
        let node = self.node_at(at)?;
        let here = node.covers(&self.locate_key(at), offset, 0);
        let (path, deeper) = descend(node, at.clone(), offset);
        (here || deeper).then_some(path)
    }

    /// Inside `path`, the first descendant key named `key` (breadth-first, bounded).
    fn find_key(&self, path: &KeyPath, key: &str) -> Option<KeyPath> {
        let start = self.node_at(path)?;
        let mut queue = vec![(path.clone(), start)];
        let mut visited = 0;
        while !queue.is_empty() && visited < 10_000 {
            let mut next = Vec::new();
            for (p, n) in queue {
                for (seg, _, c) in n.children() {
                    visited += 1;
                    let cp = KeyPath({
                        let mut v = p.0.clone();
                        v.push(seg.clone());
                        v
                    });
                    if seg == PathSeg::Key(key.to_string()) {
                        return Some(cp);
                    }
                    next.push((cp, c));
                }
            }
            queue = next;
        }
        None
    }

    /// Inside `path`, the first scalar whose rendering is `found` (e.g. `integer `-3``).
    fn find_scalar(&self, path: &KeyPath, found: &str) -> Option<KeyPath> {
        fn walk(n: Node<'_>, p: &mut Vec<PathSeg>, found: &str, budget: &mut usize) -> bool {
            if *budget == 0 {
                return false;
            }
            *budget -= 1;
            if n.scalar().as_deref() == Some(found) {
                return true;
            }
            for (seg, _, c) in n.children() {
                p.push(seg);
                if walk(c, p, found, budget) {
                    return true;
                }
                p.pop();
            }
            false
        }
        let start = self.node_at(path)?;
        let mut segs = path.0.clone();
        let mut budget = 100_000;
        walk(start, &mut segs, found, &mut budget).then_some(KeyPath(segs))
    }

    /// 1-based line and column (in characters) of byte `offset`.
    pub fn line_col(&self, offset: usize) -> (usize, usize) {
        let offset = floor_boundary(self.text, offset.min(self.text.len()));
        let before = &self.text[..offset];
        let line = before.matches('\n').count() + 1;
        let line_start = before.rfind('\n').map_or(0, |i| i + 1);
        (line, self.text[line_start..offset].chars().count() + 1)
    }

    /// The source line at `span` with carets under it.
    pub fn snippet(&self, span: &Range<usize>) -> String {
        let start = floor_boundary(self.text, span.start.min(self.text.len()));
        let (line, col) = self.line_col(start);
        let line_start = self.text[..start].rfind('\n').map_or(0, |i| i + 1);
        let line_end = self.text[start..].find('\n').map_or(self.text.len(), |i| start + i);
        let src: String = self.text[line_start..line_end].chars().take(160).collect();
        let end = floor_boundary(self.text, span.end.min(line_end).max(start));
        let width = self.text[start..end].chars().count().clamp(1, 160usize.saturating_sub(col - 1).max(1));
        let gutter = line.to_string();
        let pad = " ".repeat(gutter.len());
        let src = src.replace('\t', " ");
        format!("{pad} |\n{gutter} | {src}\n{pad} | {}{}", " ".repeat((col - 1).min(160)), "^".repeat(width))
    }

    /// Places a library diagnostic in the file.
    pub fn place(&self, origin: &str, d: &Diagnostic) -> Located {
        let span = self.locate(&d.path);
        Located {
            severity: d.severity,
            origin: origin.to_string(),
            line_col: span.as_ref().map(|s| self.line_col(s.start)),
            path: if d.path.is_root() { String::new() } else { d.path.to_string() },
            detail: d.detail(),
            snippet: span.as_ref().map(|s| self.snippet(s)),
        }
    }

    /// Turns a `toml` deserialization or syntax error into a placed diagnostic; `at` is where
    /// serde failed ([`key_path`]).
    pub fn from_toml_error(&self, origin: &str, e: &toml::de::Error, at: &KeyPath) -> Located {
        let message = e.message().trim().to_string();
        let mut d = rewrite_serde_message(&message);
        // `at` is exact down to an internally tagged enum (serde buffers those, so errors inside
        // carry no deeper path). toml's span is finer when it lies inside `at` (a value, a key),
        // coarser otherwise (a whole array of tables): then point at `at` itself.
        let mut span = e.span();
        let mut path = at.clone();
        if self.doc.is_some() {
            match span.as_ref().and_then(|s| self.path_within(at, s.start)) {
                Some(p) => path = p,
                None => span = self.locate(at).or(span),
            }
            // Narrow to the key or value the message is about, looking in the node first and
            // then in its ancestors, but not above `at`: the error is inside it.
            let mut scope = path.clone();
            let refined = loop {
                let found = match &d.subject {
                    // An unknown key that serde's path already ends at.
                    Subject::Key(k) if matches!(scope.segments().last(), Some(PathSeg::Key(x)) if x == k) => {
                        Some(scope.clone())
                    }
                    Subject::Key(k) => self.find_key(&scope, k),
                    Subject::Scalar(f) => self.find_scalar(&scope, f),
                    Subject::None => None,
                };
                if found.is_some() || scope.0.len() <= at.0.len() || scope.0.pop().is_none() {
                    break found;
                }
            };
            if let Some(p) = refined {
                let key_span = if d.is_unknown_key { self.locate_key(&p) } else { None };
                if let Some(s) = key_span.or_else(|| self.locate(&p)) {
                    span = Some(s);
                }
                path = p;
            }
        }
        if let Some(word) = &d.word {
            if let Some(s) = did_you_mean(word, d.candidates.iter().map(String::as_str)) {
                d.diag = d.diag.help(format!("did you mean `{s}`?"));
            }
        }
        d.diag.path = path;
        let mut placed = Located {
            severity: Severity::Error,
            origin: origin.to_string(),
            line_col: span.as_ref().map(|s| self.line_col(s.start)),
            path: if d.diag.path.is_root() { String::new() } else { d.diag.path.to_string() },
            detail: d.diag.detail(),
            snippet: span.as_ref().map(|s| self.snippet(s)),
        };
        if self.doc.is_none() {
            // A syntax error: toml's message already says what it expected.
            placed.detail = format!("invalid TOML: {}", message.replace('\n', "; "));
        }
        placed
    }
}

/// From `node` at `path`, down through the children that cover byte `offset`; whether it moved.
fn descend(mut node: Node<'_>, mut path: KeyPath, offset: usize) -> (KeyPath, bool) {
    let depth = path.0.len();
    for _ in 0..64 {
        match node.children().into_iter().find(|(_, ks, c)| c.covers(ks, offset, 0)) {
            Some((seg, _, child)) => {
                path.0.push(seg);
                node = child;
            }
            None => break,
        }
    }
    let moved = path.0.len() > depth;
    (path, moved)
}

/// serde_path_to_error's path as a scenario key path. Variants of externally tagged enums are
/// keys in TOML; toml's private key for date-times is dropped (the path ends at the value).
pub fn key_path(p: &serde_path_to_error::Path) -> KeyPath {
    use serde_path_to_error::Segment;
    let mut out = KeyPath::root();
    for seg in p {
        out.0.push(match seg {
            Segment::Seq { index } => PathSeg::Index(*index),
            Segment::Map { key } | Segment::Enum { variant: key } if !key.starts_with("$__toml_private") => {
                PathSeg::Key(key.clone())
            }
            _ => break,
        });
    }
    out
}

fn floor_boundary(s: &str, mut i: usize) -> usize {
    while i > 0 && !s.is_char_boundary(i) {
        i -= 1;
    }
    i
}

enum Subject {
    Key(String),
    Scalar(String),
    None,
}

struct Rewritten {
    diag: Diagnostic,
    subject: Subject,
    is_unknown_key: bool,
    /// An unknown key or value, for "did you mean" among `candidates`.
    word: Option<String>,
    candidates: Vec<String>,
}

/// Serde's type names in the words of a scenario file.
fn plain_type(s: &str) -> String {
    let s = s.trim();
    let t = match s {
        "usize" | "u64" | "u32" | "u16" | "u8" => "a non-negative integer",
        "i64" | "i32" => "an integer",
        "f64" | "f32" => "a number",
        "a sequence" | "sequence" => "an array",
        "a map" | "map" => "a table",
        "a boolean" | "bool" => "true or false",
        "a string" | "string" => "a string",
        _ if s.starts_with("struct ") || s.starts_with("internally tagged enum") || s.starts_with("enum ") => "a table",
        _ if s.starts_with("an array of length") || s.starts_with("a tuple of size") => {
            return s.replace("a tuple of size", "an array of length")
        }
        _ => return s.to_string(),
    };
    t.to_string()
}

fn backticked(s: &str) -> Vec<String> {
    s.split('`').skip(1).step_by(2).map(str::to_string).collect()
}

/// Rewrites serde's messages into "what: expected …, found …" with the subject to look for.
fn rewrite_serde_message(m: &str) -> Rewritten {
    let plain = |msg: &str| Rewritten {
        diag: Diagnostic::error(KeyPath::root(), msg.to_string()),
        subject: Subject::None,
        is_unknown_key: false,
        word: None,
        candidates: Vec::new(),
    };
    if let Some(rest) = m.strip_prefix("invalid type: ").or_else(|| m.strip_prefix("invalid value: ")) {
        let kind = if m.starts_with("invalid type") { "wrong type" } else { "invalid value" };
        if let Some((found, expected)) = rest.rsplit_once(", expected ") {
            let found_plain = match found {
                "sequence" => "an array".to_string(),
                "map" => "a table".to_string(),
                f => f.to_string(),
            };
            return Rewritten {
                diag: Diagnostic::error(KeyPath::root(), kind).expected_found(plain_type(expected), found_plain),
                subject: Subject::Scalar(found.to_string()),
                is_unknown_key: false,
                word: None,
                candidates: Vec::new(),
            };
        }
    }
    if let Some(rest) = m.strip_prefix("invalid length ") {
        if let Some((n, expected)) = rest.split_once(", expected ") {
            return plain_inner(
                Diagnostic::error(KeyPath::root(), "wrong number of elements")
                    .expected_found(plain_type(expected), format!("{n} elements")),
            );
        }
    }
    if let Some(rest) = m.strip_prefix("missing field ") {
        let key = rest.trim_matches('`').to_string();
        return Rewritten {
            diag: Diagnostic::error(KeyPath::root(), format!("missing required key `{key}`"))
                .expected_found(format!("a `{key}` key in this table"), "none"),
            subject: Subject::None,
            is_unknown_key: false,
            word: None,
            candidates: Vec::new(),
        };
    }
    for (prefix, what) in [("unknown field ", "unknown key"), ("unknown variant ", "unknown value")] {
        if let Some(rest) = m.strip_prefix(prefix) {
            let names = backticked(rest);
            let Some(word) = names.first().cloned() else { return plain(m) };
            let candidates: Vec<String> = names[1..].to_vec();
            let expected = if candidates.is_empty() {
                "no keys here".to_string()
            } else {
                format!("one of {}", candidates.join(", "))
            };
            return Rewritten {
                diag: Diagnostic::error(KeyPath::root(), format!("{what} `{word}`"))
                    .expected_found(expected, format!("`{word}`")),
                subject: if what == "unknown key" { Subject::Key(word.clone()) } else { Subject::None },
                is_unknown_key: what == "unknown key",
                word: Some(word),
                candidates,
            };
        }
    }
    if m.contains("recursion limit exceeded") {
        return plain("nesting too deep: arrays or tables nested beyond TOML's recursion limit");
    }
    if let Some(key) = backticked(m).into_iter().next() {
        // Our own messages name the key they are about in backticks.
        return Rewritten {
            diag: Diagnostic::error(KeyPath::root(), m.to_string()),
            subject: Subject::Key(key),
            is_unknown_key: false,
            word: None,
            candidates: Vec::new(),
        };
    }
    plain(m)
}

fn plain_inner(d: Diagnostic) -> Rewritten {
    Rewritten { diag: d, subject: Subject::None, is_unknown_key: false, word: None, candidates: Vec::new() }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DOC: &str = "name = \"x\"\n[gains]\nk1 = 1.0\n\n[[phases]]\nstart_s = 0.0\ncentre.x = { poly = [0.0, 0.5] }\nshape = { kind = \"offsets\", offsets = [[0, 0, 0], [1, 2, 3]] }\n\n[[phases]]\nstart_s = 20.0\n";

    #[test]
    fn key_paths_find_their_lines() {
        let m = SourceMap::new(DOC);
        let at = |p: &str| m.locate(&KeyPath::parse(p)).map(|s| m.line_col(s.start));
        assert_eq!(at("name"), Some((1, 8)));
        assert_eq!(at("gains.k1"), Some((3, 6)));
        assert_eq!(at("gains.k4"), Some((2, 2)), "a missing key points at its table");
        assert_eq!(at("phases[1].start_s"), Some((11, 11)));
        assert_eq!(at("phases[0].centre.x.poly[1]"), Some((7, 27)));
        assert_eq!(at("phases[0].shape.offsets[1]"), Some((8, 51)));
        assert_eq!(at("phases[0].shape.offsets[1][2]"), Some((8, 58)));
        assert_eq!(at("nothing.here"), None);
        assert_eq!(m.path_at(DOC.find("0.5").unwrap()).to_string(), "phases[0].centre.x.poly[1]");
        assert_eq!(m.path_at(DOC.find("20.0").unwrap()).to_string(), "phases[1].start_s");
    }

    #[test]
    fn serde_messages_become_expected_found() {
        let r = rewrite_serde_message("invalid type: integer `3`, expected a string");
        assert_eq!(r.diag.detail(), "wrong type: expected a string, found integer `3`");
        let r = rewrite_serde_message("invalid value: integer `-3`, expected usize");
        assert_eq!(r.diag.detail(), "invalid value: expected a non-negative integer, found integer `-3`");
        let r = rewrite_serde_message("unknown field `radus`, expected `radius` or `phase_deg`");
        assert_eq!(r.diag.detail(), "unknown key `radus`: expected one of radius, phase_deg, found `radus`");
        assert_eq!(r.candidates, vec!["radius", "phase_deg"]);
        let r = rewrite_serde_message("missing field `duration_s`");
        assert!(r.diag.detail().starts_with("missing required key `duration_s`"));
    }
}
