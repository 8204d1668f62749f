//! `--vary KEY=DIST`: which scenario key a sweep varies, how its values are drawn, and how a
//! drawn value is written into the scenario's TOML document.
//!
//! - KEY is a dotted path with 0-based array indices, as in diagnostics:
//!   `safety.gamma`, `phases[1].start_s`, `agents[2].p[0]`.
//! - DIST is `uniform(a,b)` (a < b; a + (b − a)·u with u uniform in [0, 1)), `normal(m,s)`
//!   (s ≥ 0; Box–Muller from two uniforms) or `choice(x1,x2,…)` (each with probability 1/k).
//!   `choice` keeps integers: `choice(1,2)` writes TOML integers, so integer keys
//!   (`simulation.record_every`) can be varied; `uniform` and `normal` always write floats.
//!
//! Values are written into a [`toml_edit::DocumentMut`] of the scenario's text, which keeps
//! everything else of the file (comments, layout) in place, so that a diagnostic about a varied
//! value points at the key's own line in the file.

use rand::Rng;
use skein::scenario::{KeyPath, PathSeg};
use toml_edit::{DocumentMut, InlineTable, Item, Table, Value};

/// A number written into a scenario: an integer where the distribution gives one
/// (`choice` of integer literals), a float otherwise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Num {
    /// A TOML integer.
    Int(i64),
    /// A TOML float (finite).
    Float(f64),
}

impl Num {
    /// The value as f64.
    pub fn as_f64(self) -> f64 {
        match self {
            Num::Int(i) => i as f64,
            Num::Float(f) => f,
        }
    }

    fn to_value(self) -> Value {
        match self {
            Num::Int(i) => Value::from(i),
            Num::Float(f) => Value::from(f),
        }
    }
}

impl std::fmt::Display for Num {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Num::Int(i) => write!(f, "{i}"),
            Num::Float(x) => f.write_str(ryu::Buffer::new().format(*x)),
        }
    }
}

/// A distribution of `--vary`.
#[derive(Debug, Clone, PartialEq)]
pub enum Dist {
    /// Uniform on [a, b) (a < b).
    Uniform(f64, f64),
    /// Normal with mean m and standard deviation s (s ≥ 0).
    Normal(f64, f64),
    /// One of the values, each with probability 1/k.
    Choice(Vec<Num>),
}

impl Dist {
    /// One draw from `rng`.
    pub fn draw(&self, rng: &mut impl Rng) -> Num {
        match self {
            Dist::Uniform(a, b) => {
                let u: f64 = rng.random();
                // a + (b − a)·u can round up to b for u close to 1: keep the interval half-open.
                let x = a + (b - a) * u;
                Num::Float(if x < *b { x } else { *a })
            }
            Dist::Normal(m, s) => {
                let u1 = 1.0 - rng.random::<f64>(); // (0, 1]
                let u2: f64 = rng.random();
                Num::Float(m + s * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos())
            }
            Dist::Choice(v) => v[rng.random_range(0..v.len())],
        }
    }

    /// The values the scenario is checked with before any run: both ends of a uniform, the
    /// mean of a normal (it has no ends; the values drawn are checked run by run), every choice.
    /// Each with a word for messages.
    pub fn representatives(&self) -> Vec<(Num, String)> {
        match self {
            Dist::Uniform(a, b) => {
                vec![(Num::Float(*a), "its lower end".into()), (Num::Float(*b), "its upper end".into())]
            }
            Dist::Normal(m, _) => vec![(Num::Float(*m), "its mean".into())],
            Dist::Choice(v) => {
                let mut out: Vec<(Num, String)> = Vec::new();
                for (k, x) in v.iter().enumerate() {
                    if !out.iter().any(|(y, _)| y == x) {
                        out.push((*x, format!("choice {}", k + 1)));
                    }
                }
                out
            }
        }
    }
}

/// One `--vary KEY=DIST`, parsed.
#[derive(Debug, Clone, PartialEq)]
pub struct VarySpec {
    /// The argument as given (`safety.gamma=uniform(1,3)`), for messages and the manifest.
    pub arg: String,
    /// The key as given (`safety.gamma`): the runs.csv column name.
    pub key: String,
    /// The key's path.
    pub path: KeyPath,
    /// How values are drawn.
    pub dist: Dist,
}

/// Parses `KEY=DIST` (clap's value parser for `--vary`: a malformed one is a command-line
/// error, exit status 2). The message says what is wrong and what is expected.
pub fn parse_spec(arg: &str) -> Result<VarySpec, String> {
    let Some((key, dist)) = arg.split_once('=') else {
        return Err(format!("expected KEY=DIST (e.g. `safety.gamma=uniform(1,3)`), found no `=` in `{arg}`"));
    };
    let (key, dist) = (key.trim(), dist.trim());
    let path = parse_path(key).map_err(|e| format!("key `{key}`: {e}"))?;
    let dist = parse_dist(dist).map_err(|e| format!("key `{key}`: distribution `{dist}`: {e}"))?;
    Ok(VarySpec { arg: format!("{key}={}", dist_text(arg)), key: key.to_string(), path, dist })
}

/// The distribution text of `arg` without spaces (for the canonical argument).
fn dist_text(arg: &str) -> String {
    arg.split_once('=').map_or("", |(_, d)| d).chars().filter(|c| !c.is_whitespace()).collect()
}

/// Parses a strict dotted key path: keys of letters, digits, `_` and `-`, each followed by any
/// number of `[index]`.
pub fn parse_path(s: &str) -> Result<KeyPath, String> {
    if s.is_empty() {
        return Err("empty key: expected a dotted path such as `safety.gamma` or `agents[2].p[0]`".into());
    }
    let mut segs = Vec::new();
    for part in s.split('.') {
        let (name, mut rest) = part.find('[').map_or((part, ""), |i| (&part[..i], &part[i..]));
        if name.is_empty() {
            return Err(format!(
                "empty key segment in `{s}`: expected a dotted path such as `safety.gamma` or `agents[2].p[0]`"
            ));
        }
        if let Some(c) = name.chars().find(|c| !(c.is_ascii_alphanumeric() || *c == '_' || *c == '-')) {
            return Err(format!("`{name}` contains `{c}`: keys are letters, digits, `_` and `-`"));
        }
        segs.push(PathSeg::Key(name.to_string()));
        while !rest.is_empty() {
            let Some(inner) = rest.strip_prefix('[') else {
                return Err(format!("unexpected `{rest}` after `{name}`: expected `[index]` or `.key`"));
            };
            let Some(end) = inner.find(']') else {
                return Err(format!("unclosed `[` in `{part}`"));
            };
            let idx = &inner[..end];
            let i: usize =
                idx.parse().map_err(|_| format!("index `[{idx}]` in `{part}`: expected a non-negative integer"))?;
            segs.push(PathSeg::Index(i));
            rest = &inner[end + 1..];
        }
    }
    Ok(KeyPath(segs))
}

/// Parses a number of a distribution: finite; an integer literal (no `.`, `e`) stays one.
fn parse_num(s: &str) -> Result<Num, String> {
    let s = s.trim();
    if s.is_empty() {
        return Err("an empty argument: expected a number".into());
    }
    let literal_int = s.bytes().enumerate().all(|(k, b)| b.is_ascii_digit() || (k == 0 && (b == b'-' || b == b'+')));
    if literal_int {
        if let Ok(i) = s.parse::<i64>() {
            return Ok(Num::Int(i));
        }
    }
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() => Ok(Num::Float(x)),
        Ok(_) => Err(format!("`{s}` is not finite: expected a finite number")),
        Err(_) => Err(format!("`{s}` is not a number")),
    }
}

/// Parses `uniform(a,b)`, `normal(m,s)` or `choice(x,…)`.
pub fn parse_dist(s: &str) -> Result<Dist, String> {
    const KINDS: [&str; 3] = ["uniform", "normal", "choice"];
    let expected = "expected uniform(a,b), normal(m,s) or choice(x1,x2,…)";
    let Some(open) = s.find('(') else {
        return Err(format!("{expected}, found no `(`"));
    };
    let name = s[..open].trim();
    let Some(body) = s[open + 1..].trim_end().strip_suffix(')') else {
        return Err(format!("{expected}: missing the closing `)`"));
    };
    if !KINDS.contains(&name) {
        let hint =
            skein::scenario::did_you_mean(name, KINDS).map_or(String::new(), |m| format!(" (did you mean `{m}`?)"));
        return Err(format!("unknown distribution `{name}`{hint}: {expected}"));
    }
    let args: Vec<Num> = if body.trim().is_empty() {
        Vec::new()
    } else {
        body.split(',')
            .enumerate()
            .map(|(k, a)| parse_num(a).map_err(|e| format!("argument {}: {e}", k + 1)))
            .collect::<Result<_, _>>()?
    };
    let two = |what: &str| -> Result<(f64, f64), String> {
        match args[..] {
            [a, b] => Ok((a.as_f64(), b.as_f64())),
            _ => Err(format!("{name}({what}) takes 2 arguments, found {}", args.len())),
        }
    };
    match name {
        "uniform" => {
            let (a, b) = two("a,b")?;
            if a < b {
                Ok(Dist::Uniform(a, b))
            } else {
                Err(format!("uniform(a,b) needs a < b, found a = {a}, b = {b} (a single value: choice({a}))"))
            }
        }
        "normal" => {
            let (m, sd) = two("m,s")?;
            if sd >= 0.0 {
                Ok(Dist::Normal(m, sd))
            } else {
                Err(format!("normal(m,s) needs a standard deviation s ≥ 0, found s = {sd}"))
            }
        }
        _ if args.is_empty() => Err("choice() needs at least one value".into()),
        _ => Ok(Dist::Choice(args)),
    }
}

/// Why a value cannot be set at a key path (`at` is the part of the path that was reached).
#[derive(Debug, Clone, PartialEq)]
pub enum SetError {
    /// A key that is not in its table (`table` is its parent, empty for the top level), with the
    /// keys the table has.
    Missing {
        /// The path of the parent table.
        table: String,
        /// The key.
        key: String,
        /// The keys the table has.
        present: Vec<String>,
    },
    /// An index past the end of an array.
    OutOfRange {
        /// The array's path.
        array: String,
        /// The index.
        index: usize,
        /// Its length.
        len: usize,
    },
    /// A path that goes on through a value that is not a table or an array (or indexes a
    /// table, or keys an array).
    Through {
        /// The path of the value.
        at: String,
        /// What it is.
        found: String,
        /// What the path needed there.
        needed: &'static str,
    },
    /// A target that is not a number.
    NotNumeric {
        /// What it is.
        found: String,
    },
}

impl std::fmt::Display for SetError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SetError::Missing { table, key, present } => {
                let table = if table.is_empty() { "the top level".to_string() } else { format!("[{table}]") };
                write!(f, "no key `{key}` in {table}")?;
                if let Some(m) = skein::scenario::did_you_mean(key, present.iter().map(String::as_str)) {
                    write!(f, " (did you mean `{m}`?)")?;
                }
                Ok(())
            }
            SetError::OutOfRange { array, index, len } => {
                write!(
                    f,
                    "index {index} is out of range: {array} has {len} elements (indices 0 to {})",
                    len.max(&1) - 1
                )
            }
            SetError::Through { at, found, needed } => write!(f, "{at} is {found}, not {needed}"),
            SetError::NotNumeric { found } => write!(f, "is {found}, not a number: --vary sets numeric keys only"),
        }
    }
}

fn describe_value(v: &Value) -> String {
    match v {
        Value::String(s) => format!("a string ({:?})", s.value()),
        Value::Integer(i) => format!("an integer ({})", i.value()),
        Value::Float(x) => format!("a number ({})", x.value()),
        Value::Boolean(b) => format!("a boolean ({})", b.value()),
        Value::Datetime(d) => format!("a date-time ({})", d.value()),
        Value::Array(_) => "an array".into(),
        Value::InlineTable(_) => "a table".into(),
    }
}

fn describe_item(i: &Item) -> String {
    match i {
        Item::Value(v) => describe_value(v),
        Item::Table(_) => "a table".into(),
        Item::ArrayOfTables(_) => "an array of tables".into(),
        Item::None => "nothing".into(),
    }
}

/// What setting a value found at the key.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Set {
    /// A number was there and was replaced.
    Replaced,
    /// The key (and any missing tables on the way) was added: a key the scenario leaves at its
    /// default. Whether the format knows it is for deserialization to say.
    Added,
}

/// Writes `value` at `path` in `doc`. Existing numbers are replaced keeping their decoration
/// (spacing, comments); a missing key is added to its table (with any missing tables on the
/// way); anything else is a [`SetError`] that names where the path stopped.
pub fn set(doc: &mut DocumentMut, path: &KeyPath, value: Num) -> Result<Set, SetError> {
    let segs = path.segments();
    set_in_table(doc.as_table_mut(), segs, &mut KeyPath::root(), value)
}

fn here(at: &KeyPath) -> String {
    if at.is_root() {
        String::new()
    } else {
        at.to_string()
    }
}

fn set_in_table(t: &mut Table, segs: &[PathSeg], at: &mut KeyPath, value: Num) -> Result<Set, SetError> {
    let Some((first, rest)) = segs.split_first() else {
        return Err(SetError::NotNumeric { found: "a table".into() });
    };
    let PathSeg::Key(k) = first else {
        return Err(SetError::Through { at: here(at), found: "a table".into(), needed: "an array" });
    };
    if !t.contains_key(k) {
        let present = t.iter().map(|(k, _)| k.to_string()).collect();
        if rest.iter().any(|s| matches!(s, PathSeg::Index(_))) {
            return Err(SetError::Missing { table: here(at), key: k.clone(), present });
        }
        // Add the key; tables on the way become inline tables of this one.
        t.insert(k, Item::Value(nested(rest, value)));
        return Ok(Set::Added);
    }
    at.0.push(first.clone());
    let item = t.get_mut(k).expect("present");
    set_in_item(item, rest, at, value)
}

/// `value` wrapped in inline tables for the keys of `rest`.
fn nested(rest: &[PathSeg], value: Num) -> Value {
    match rest.split_first() {
        None => value.to_value(),
        Some((PathSeg::Key(k), more)) => {
            let mut t = InlineTable::new();
            t.insert(k, nested(more, value));
            Value::InlineTable(t)
        }
        Some((PathSeg::Index(_), _)) => unreachable!("checked by the caller: no index in an added path"),
    }
}

fn set_in_item(item: &mut Item, segs: &[PathSeg], at: &mut KeyPath, value: Num) -> Result<Set, SetError> {
    match item {
        Item::Table(t) if !segs.is_empty() => set_in_table(t, segs, at, value),
        Item::ArrayOfTables(a) if !segs.is_empty() => {
            let PathSeg::Index(i) = segs[0] else {
                return Err(SetError::Through { at: here(at), found: "an array of tables".into(), needed: "a table" });
            };
            let len = a.len();
            let Some(t) = a.get_mut(i) else {
                return Err(SetError::OutOfRange { array: here(at), index: i, len });
            };
            at.0.push(PathSeg::Index(i));
            set_in_table(t, &segs[1..], at, value)
        }
        Item::Value(v) => set_in_value(v, segs, at, value),
        other if segs.is_empty() => Err(SetError::NotNumeric { found: describe_item(other) }),
        other => {
            let needed = if matches!(segs[0], PathSeg::Index(_)) { "an array" } else { "a table" };
            Err(SetError::Through { at: here(at), found: describe_item(other), needed })
        }
    }
}

fn set_in_value(v: &mut Value, segs: &[PathSeg], at: &mut KeyPath, value: Num) -> Result<Set, SetError> {
    let Some((first, rest)) = segs.split_first() else {
        return match v {
            Value::Integer(_) | Value::Float(_) => {
                let decor = v.decor().clone();
                *v = value.to_value();
                *v.decor_mut() = decor;
                Ok(Set::Replaced)
            }
            other => Err(SetError::NotNumeric { found: describe_value(other) }),
        };
    };
    match (v, first) {
        (Value::InlineTable(t), PathSeg::Key(k)) => {
            if !t.contains_key(k) {
                let present = t.iter().map(|(k, _)| k.to_string()).collect();
                if rest.iter().any(|s| matches!(s, PathSeg::Index(_))) {
                    return Err(SetError::Missing { table: here(at), key: k.clone(), present });
                }
                t.insert(k, nested(rest, value));
                return Ok(Set::Added);
            }
            at.0.push(first.clone());
            set_in_value(t.get_mut(k).expect("present"), rest, at, value)
        }
        (Value::Array(a), PathSeg::Index(i)) => {
            let len = a.len();
            let Some(x) = a.get_mut(*i) else {
                return Err(SetError::OutOfRange { array: here(at), index: *i, len });
            };
            at.0.push(first.clone());
            set_in_value(x, rest, at, value)
        }
        (other, seg) => {
            let needed = if matches!(seg, PathSeg::Index(_)) { "an array" } else { "a table" };
            Err(SetError::Through { at: here(at), found: describe_value(other), needed })
        }
    }
}

/// The number at `path` in `doc`, if there is one.
pub fn get(doc: &DocumentMut, path: &KeyPath) -> Option<f64> {
    let mut item: &Item = doc.as_item();
    let mut segs = path.segments();
    while let Some((first, rest)) = segs.split_first() {
        match (item, first) {
            (Item::Table(t), PathSeg::Key(k)) => item = t.get(k)?,
            (Item::ArrayOfTables(a), PathSeg::Index(i)) => {
                let t = a.get(*i)?;
                return value_in_table(t, rest);
            }
            (Item::Value(v), _) => return value_in(v, segs),
            _ => return None,
        }
        segs = rest;
    }
    match item {
        Item::Value(v) => value_in(v, &[]),
        _ => None,
    }
}

fn value_in_table(t: &Table, segs: &[PathSeg]) -> Option<f64> {
    let (PathSeg::Key(k), rest) = segs.split_first()? else { return None };
    match t.get(k)? {
        Item::Value(v) => value_in(v, rest),
        Item::Table(t) => value_in_table(t, rest),
        Item::ArrayOfTables(a) => match rest.split_first()? {
            (PathSeg::Index(i), more) => value_in_table(a.get(*i)?, more),
            _ => None,
        },
        Item::None => None,
    }
}

fn value_in(v: &Value, segs: &[PathSeg]) -> Option<f64> {
    match (v, segs.split_first()) {
        (Value::Integer(i), None) => Some(*i.value() as f64),
        (Value::Float(f), None) => Some(*f.value()),
        (Value::InlineTable(t), Some((PathSeg::Key(k), rest))) => value_in(t.get(k)?, rest),
        (Value::Array(a), Some((PathSeg::Index(i), rest))) => value_in(a.get(*i)?, rest),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn distributions_parse_and_reject_what_is_malformed() {
        assert_eq!(parse_dist("uniform(1,3)"), Ok(Dist::Uniform(1.0, 3.0)));
        assert_eq!(parse_dist("uniform( -1.5 , 2e-1 )"), Ok(Dist::Uniform(-1.5, 0.2)));
        assert_eq!(parse_dist("normal(0.5,0.1)"), Ok(Dist::Normal(0.5, 0.1)));
        assert_eq!(parse_dist("normal(0.5,0)"), Ok(Dist::Normal(0.5, 0.0)));
        assert_eq!(parse_dist("choice(20,25)"), Ok(Dist::Choice(vec![Num::Int(20), Num::Int(25)])));
        assert_eq!(parse_dist("choice(1,2.5)"), Ok(Dist::Choice(vec![Num::Int(1), Num::Float(2.5)])));
        assert_eq!(parse_dist("choice(-3)"), Ok(Dist::Choice(vec![Num::Int(-3)])));
        let err = |s: &str| parse_dist(s).unwrap_err();
        assert!(err("uniform(3,1)").contains("needs a < b, found a = 3, b = 1"), "{}", err("uniform(3,1)"));
        assert!(err("uniform(1,1)").contains("a < b"));
        assert!(err("normal(0,-1)").contains("s ≥ 0, found s = -1"));
        assert!(err("choice()").contains("at least one value"));
        assert!(err("foo(1)").contains("unknown distribution `foo`"));
        assert!(err("unifrom(1,2)").contains("did you mean `uniform`?"));
        assert!(err("uniform(1,x)").contains("argument 2: `x` is not a number"));
        assert!(err("uniform(1,inf)").contains("not finite"));
        assert!(err("uniform(1,2,3)").contains("takes 2 arguments, found 3"));
        assert!(err("uniform(1,)").contains("argument 2: an empty argument"));
        assert!(err("uniform(1,2").contains("closing `)`"));
        assert!(err("uniform").contains("no `(`"));
        assert!(err("choice(nan)").contains("not finite") || err("choice(nan)").contains("not a number"));
    }

    #[test]
    fn specs_name_their_key() {
        let s = parse_spec("phases[1].start_s = choice(20, 25)").unwrap();
        assert_eq!(s.key, "phases[1].start_s");
        assert_eq!(s.arg, "phases[1].start_s=choice(20,25)");
        assert_eq!(s.path.to_string(), "phases[1].start_s");
        assert!(parse_spec("safety.gamma").unwrap_err().contains("no `=`"));
        assert!(parse_spec("safety..gamma=uniform(1,2)").unwrap_err().contains("empty key segment"));
        assert!(parse_spec("agents[x].p=uniform(1,2)").unwrap_err().contains("index `[x]`"));
        assert!(parse_spec("agents[1.p=uniform(1,2)").unwrap_err().contains("unclosed `[`"));
        assert!(parse_spec("a b=uniform(1,2)").unwrap_err().contains("contains ` `"));
        assert!(parse_spec("=uniform(1,2)").unwrap_err().contains("empty key"));
        let p = parse_path("agents[2].p[0]").unwrap();
        assert_eq!(
            p.0,
            vec![PathSeg::Key("agents".into()), PathSeg::Index(2), PathSeg::Key("p".into()), PathSeg::Index(0)]
        );
    }

    #[test]
    fn draws_stay_in_range_and_follow_the_seed() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let u = Dist::Uniform(1.0, 3.0);
        for _ in 0..1000 {
            let x = u.draw(&mut rng).as_f64();
            assert!((1.0..3.0).contains(&x));
        }
        let c = Dist::Choice(vec![Num::Int(1), Num::Int(2)]);
        let mut seen = [false; 2];
        for _ in 0..100 {
            match c.draw(&mut rng) {
                Num::Int(1) => seen[0] = true,
                Num::Int(2) => seen[1] = true,
                other => panic!("{other:?}"),
            }
        }
        assert_eq!(seen, [true, true]);
        let n = Dist::Normal(0.5, 0.1);
        let xs: Vec<f64> = (0..4000).map(|_| n.draw(&mut rng).as_f64()).collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
        assert!((mean - 0.5).abs() < 0.01 && (var.sqrt() - 0.1).abs() < 0.01, "{mean} {var}");
        let a: Vec<Num> = (0..5).map(|_| u.draw(&mut rand_chacha::ChaCha8Rng::seed_from_u64(9))).collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]));
    }

    const DOC: &str = "name = \"x\" # the name\n[gains]\nk1 = 1.0  # own\nk2 = 2\n\n[[agents]]\np = [0.0, 0, 2.0]\n[[agents]]\np = [1.0, 0.0, 2.0]\n\n[safety]\nmode = \"centralized\"\ndeadlock = { enabled = false }\n";

    fn doc() -> DocumentMut {
        DOC.parse().unwrap()
    }

    #[test]
    fn the_setter_replaces_numbers_in_place_and_adds_missing_keys() {
        let set_at = |path: &str, v: Num| {
            let mut d = doc();
            set(&mut d, &parse_path(path).unwrap(), v).map(|s| (s, d.to_string()))
        };
        let (s, text) = set_at("gains.k1", Num::Float(0.25)).unwrap();
        assert_eq!(s, Set::Replaced);
        assert_eq!(text, DOC.replace("k1 = 1.0  # own", "k1 = 0.25  # own"));
        let (_, text) = set_at("gains.k2", Num::Int(3)).unwrap();
        assert_eq!(text, DOC.replace("k2 = 2", "k2 = 3"));
        let (_, text) = set_at("agents[1].p[2]", Num::Float(-0.5)).unwrap();
        assert_eq!(text, DOC.replace("p = [1.0, 0.0, 2.0]", "p = [1.0, 0.0, -0.5]"));
        let (_, text) = set_at("agents[0].p[1]", Num::Float(1e-7)).unwrap();
        assert!(text.contains("p = [0.0, 0.0000001, 2.0]"), "{text}");
        // Added keys: in a table, in an inline table, with a missing table on the way.
        let (s, text) = set_at("safety.gamma", Num::Float(1.5)).unwrap();
        assert_eq!(s, Set::Added);
        assert_eq!(get(&text.parse().unwrap(), &parse_path("safety.gamma").unwrap()), Some(1.5));
        let (_, text) = set_at("safety.deadlock.hold_s", Num::Float(2.0)).unwrap();
        assert!(
            text.contains("deadlock = { enabled = false , hold_s = 2.0 }") || text.contains("hold_s = 2.0"),
            "{text}"
        );
        assert_eq!(get(&text.parse().unwrap(), &parse_path("safety.deadlock.hold_s").unwrap()), Some(2.0));
        let (_, text) = set_at("simulation.seed", Num::Int(5)).unwrap();
        assert_eq!(get(&text.parse().unwrap(), &parse_path("simulation.seed").unwrap()), Some(5.0));

        // What cannot be set.
        let e = |path: &str| set_at(path, Num::Float(1.0)).unwrap_err().to_string();
        assert_eq!(e("safety.mode"), "is a string (\"centralized\"), not a number: --vary sets numeric keys only");
        assert_eq!(e("name"), "is a string (\"x\"), not a number: --vary sets numeric keys only");
        assert_eq!(e("gains"), "is a table, not a number: --vary sets numeric keys only");
        assert_eq!(e("agents[0].p"), "is an array, not a number: --vary sets numeric keys only");
        assert_eq!(e("gains.k1.x"), "gains.k1 is a number (1), not a table");
        assert_eq!(e("gains[0]"), "gains is a table, not an array");
        assert_eq!(e("agents.p"), "agents is an array of tables, not a table");
        assert_eq!(e("agents[2].p[0]"), "index 2 is out of range: agents has 2 elements (indices 0 to 1)");
        assert_eq!(e("agents[0].p[3]"), "index 3 is out of range: agents[0].p has 3 elements (indices 0 to 2)");
        assert_eq!(e("agents[0].p[0][1]"), "agents[0].p[0] is a number (0), not an array");
        assert_eq!(e("gainz[1].k"), "no key `gainz` in the top level (did you mean `gains`?)");
    }
}
