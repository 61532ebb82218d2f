//! Typed TOML configs, Hydra-style overrides and task lookup.
//!
//! Every config struct in the workspace derives `Deserialize` with
//! `#[serde(deny_unknown_fields)]` and is read through [`parse_toml`] / [`from_table`], which
//! turn serde's messages into errors that name the file, the dotted field path and, for an
//! unknown key, the closest known key ("did you mean `learning_rate`?").
//!
//! Command lines follow Hydra: `task=NAME` picks a task config, every other `key.path=value`
//! overrides one entry of the merged TOML tree before it is deserialized. Values are TOML
//! literals (`lr=3e-4`, `sizes=[512,256]`, `pd={kp=100.0}`), and a bare word that is not a valid
//! TOML literal is taken as a string (`robot=h1_2`). Because overrides are applied to the TOML
//! tree and the typed deserialization runs afterwards, a mistyped override key or a value of the
//! wrong type is reported exactly like a mistake in the file.

use crate::error::{CoreError, Result};
use serde::de::DeserializeOwned;
use std::path::{Path, PathBuf};
use toml::{Table, Value};

/// Parses `text` (the content of `path`) into `T`, naming the field on failure.
pub fn parse_toml<T: DeserializeOwned>(text: &str, path: &Path) -> Result<T> {
    let table = parse_table(text, path)?;
    from_table(table, path)
}

/// Parses TOML text into an untyped table (syntax errors carry the line).
pub fn parse_table(text: &str, path: &Path) -> Result<Table> {
    text.parse::<Table>().map_err(|e| CoreError::Config {
        path: path.to_path_buf(),
        field: span_to_line(text, e.span()),
        message: e.message().trim().to_string(),
    })
}

fn span_to_line(text: &str, span: Option<std::ops::Range<usize>>) -> String {
    match span {
        Some(r) => {
            let line = text[..r.start.min(text.len())].matches('\n').count() + 1;
            format!("line {line}")
        }
        None => "(document)".to_string(),
    }
}

/// Deserializes a (merged, overridden) table into `T`. `path` is what the error names.
pub fn from_table<T: DeserializeOwned>(table: Table, path: &Path) -> Result<T> {
    let value = Value::Table(table);
    serde_path_to_error::deserialize(value).map_err(|e| {
        let field = e.path().to_string();
        // toml appends "in `table`" on a second line; the path already says where.
        let inner = e.inner().to_string();
        let message = with_suggestion(inner.lines().next().unwrap_or_default());
        CoreError::Config {
            path: path.to_path_buf(),
            field,
            message,
        }
    })
}

/// Adds "did you mean" to serde's `unknown field `x`, expected one of `a`, `b``.
fn with_suggestion(message: &str) -> String {
    let message = message.trim().to_string();
    let Some(rest) = message.strip_prefix("unknown field `") else {
        return message;
    };
    let Some((unknown, rest)) = rest.split_once('`') else {
        return message;
    };
    let known: Vec<&str> = rest.split('`').skip(1).step_by(2).collect();
    match closest(unknown, known.iter().copied()) {
        Some(best) => format!("{message} (did you mean `{best}`?)"),
        None => message,
    }
}

/// The candidate closest to `word` by Jaro-Winkler similarity, if it is close enough to help.
pub fn closest<'a>(word: &str, candidates: impl IntoIterator<Item = &'a str>) -> Option<&'a str> {
    candidates
        .into_iter()
        .map(|c| (strsim::jaro_winkler(word, c), c))
        .filter(|(score, _)| *score >= 0.7)
        .max_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, c)| c)
}

/// Reads and parses a TOML file into an untyped table.
pub fn read_table(path: &Path) -> Result<Table> {
    let text = std::fs::read_to_string(path).map_err(|e| CoreError::io(path, e))?;
    parse_table(&text, path)
}

/// Merges `over` into `base`: tables merge key by key, every other value replaces.
pub fn deep_merge(base: &mut Table, over: Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(Value::Table(b)), Value::Table(o)) => deep_merge(b, o),
            (_, v) => {
                base.insert(key, v);
            }
        }
    }
}

/// One `key.path=value` from the command line.
#[derive(Clone, Debug, PartialEq)]
pub struct Override {
    pub path: Vec<String>,
    pub value: Value,
    /// The argument as the user typed it, for messages.
    pub raw: String,
}

/// Splits `a.b."c.d"` into `[a, b, c.d]`: dots separate segments, a double-quoted segment
/// keeps its dots (TOML's quoted keys, e.g. a stage's `overrides."env.base"`).
fn split_key_path(key: &str) -> Option<Vec<String>> {
    let mut out = vec![String::new()];
    let mut quoted = false;
    for c in key.chars() {
        match c {
            '"' => quoted = !quoted,
            '.' if !quoted => out.push(String::new()),
            c => out.last_mut()?.push(c),
        }
    }
    (!quoted).then_some(out)
}

impl Override {
    pub fn parse(arg: &str) -> Result<Override> {
        let bad = |message: &str| CoreError::Config {
            path: PathBuf::from("<command line>"),
            field: arg.to_string(),
            message: message.to_string(),
        };
        let (key, value) = arg
            .split_once('=')
            .ok_or_else(|| bad("expected key.path=value"))?;
        let path = split_key_path(key).ok_or_else(|| bad("unterminated quote in the key path"))?;
        if path.iter().any(|p| p.is_empty()) {
            return Err(bad("empty segment in the key path"));
        }
        Ok(Override {
            path,
            value: parse_literal(value),
            raw: arg.to_string(),
        })
    }

    /// Sets the value in `table`, creating intermediate tables. Numeric segments index arrays.
    /// An integer given where the config has a float is widened, so `lr=1` works.
    pub fn apply(&self, table: &mut Table) -> Result<()> {
        let mut root = Value::Table(std::mem::take(table));
        let result = set_path(&mut root, &self.path, &self.value);
        if let Value::Table(t) = root {
            *table = t;
        }
        result.map_err(|message| CoreError::Config {
            path: PathBuf::from("<command line>"),
            field: self.raw.clone(),
            message,
        })
    }
}

fn set_path(root: &mut Value, path: &[String], value: &Value) -> std::result::Result<(), String> {
    let (last, parents) = path.split_last().ok_or("empty key")?;
    let mut node = root;
    for (depth, seg) in parents.iter().enumerate() {
        node =
            step_into(node, seg).map_err(|m| format!("at `{}`: {m}", path[..=depth].join(".")))?;
    }
    match node {
        Value::Table(t) => {
            let v = widen_like(t.get(last.as_str()), value.clone());
            t.insert(last.clone(), v);
            Ok(())
        }
        Value::Array(a) => {
            let i: usize = last
                .parse()
                .map_err(|_| format!("`{last}` is not an array index"))?;
            let len = a.len();
            let slot = a
                .get_mut(i)
                .ok_or_else(|| format!("index {i} out of range (length {len})"))?;
            *slot = widen_like(Some(slot), value.clone());
            Ok(())
        }
        other => Err(format!("cannot set a key inside a {}", other.type_str())),
    }
}

fn step_into<'a>(node: &'a mut Value, seg: &str) -> std::result::Result<&'a mut Value, String> {
    match node {
        Value::Table(t) => Ok(t
            .entry(seg.to_string())
            .or_insert_with(|| Value::Table(Table::new()))),
        Value::Array(a) => {
            let i: usize = seg
                .parse()
                .map_err(|_| format!("`{seg}` is not an array index"))?;
            let len = a.len();
            a.get_mut(i)
                .ok_or_else(|| format!("index {i} out of range (length {len})"))
        }
        other => Err(format!("is a {}, not a table", other.type_str())),
    }
}

fn widen_like(existing: Option<&Value>, value: Value) -> Value {
    match (existing, value) {
        (Some(Value::Float(_)), Value::Integer(i)) => Value::Float(i as f64),
        (Some(Value::String(_)), v @ (Value::Integer(_) | Value::Float(_) | Value::Boolean(_))) => {
            // `name=1` where a string is expected: keep what the user typed.
            Value::String(literal_text(&v))
        }
        (_, v) => v,
    }
}

fn literal_text(v: &Value) -> String {
    match v {
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// A TOML literal, or the text itself as a string when it is not one.
pub fn parse_literal(text: &str) -> Value {
    let doc = format!("v = {text}");
    match doc.parse::<Table>() {
        Ok(mut t) => t
            .remove("v")
            .unwrap_or_else(|| Value::String(text.to_string())),
        Err(_) => Value::String(text.to_string()),
    }
}

/// Applies overrides in order.
pub fn apply_overrides(table: &mut Table, overrides: &[Override]) -> Result<()> {
    overrides.iter().try_for_each(|o| o.apply(table))
}

/// A binary's command line split Hydra-style.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CliArgs {
    /// `task=NAME`, if given.
    pub task: Option<String>,
    /// Every other `key=value`, in order.
    pub overrides: Vec<Override>,
    /// Arguments without `=` (subcommands, paths), in order.
    pub positional: Vec<String>,
}

impl CliArgs {
    pub fn parse<I: IntoIterator<Item = String>>(args: I) -> Result<CliArgs> {
        let mut out = CliArgs::default();
        for arg in args {
            if let Some(name) = arg.strip_prefix("task=") {
                out.task = Some(name.to_string());
            } else if arg.contains('=') && !arg.starts_with('-') {
                out.overrides.push(Override::parse(&arg)?);
            } else {
                out.positional.push(arg);
            }
        }
        Ok(out)
    }

    /// Removes and returns the value of a plain (non-config) override like `resume=PATH`.
    pub fn take(&mut self, key: &str) -> Option<Value> {
        let i = self
            .overrides
            .iter()
            .position(|o| o.path.len() == 1 && o.path[0] == key)?;
        Some(self.overrides.remove(i).value)
    }

    /// [`CliArgs::take`] as text: a string value as is, any other literal as TOML writes it
    /// (`threads=2` gives `"2"`).
    pub fn take_string(&mut self, key: &str) -> Option<String> {
        self.take(key).map(|v| match v {
            Value::String(s) => s,
            other => other.to_string(),
        })
    }

    /// [`CliArgs::take_string`] parsed as `T` (`threads=2`); `None` when absent, an error
    /// naming the key when the value does not parse.
    pub fn take_parsed<T>(&mut self, key: &str) -> Result<Option<T>>
    where
        T: std::str::FromStr,
        T::Err: std::fmt::Display,
    {
        self.take_string(key)
            .map(|v| {
                v.parse().map_err(|e| CoreError::Config {
                    path: PathBuf::from("<command line>"),
                    field: key.to_string(),
                    message: format!("`{v}`: {e}"),
                })
            })
            .transpose()
    }
}

/// Loads a config file that may name a parent with `inherits = "NAME"` (resolved by `resolve`
/// to a path), merging parent first. Cycles are an error.
pub fn load_with_inherits(path: &Path, resolve: &dyn Fn(&str) -> Option<PathBuf>) -> Result<Table> {
    let mut chain: Vec<(PathBuf, Table)> = Vec::new();
    let mut current = path.to_path_buf();
    loop {
        if chain.iter().any(|(p, _)| p == &current) {
            return Err(CoreError::Config {
                path: current,
                field: "inherits".into(),
                message: "inheritance cycle".into(),
            });
        }
        let mut table = read_table(&current)?;
        let parent = match table.remove("inherits") {
            None => None,
            Some(Value::String(name)) => Some(resolve(&name).ok_or_else(|| CoreError::Config {
                path: current.clone(),
                field: "inherits".into(),
                message: format!("no config named `{name}`"),
            })?),
            Some(other) => {
                return Err(CoreError::Config {
                    path: current.clone(),
                    field: "inherits".into(),
                    message: format!("expected a string, found {}", other.type_str()),
                });
            }
        };
        chain.push((current.clone(), table));
        match parent {
            Some(p) => current = p,
            None => break,
        }
    }
    let mut merged = Table::new();
    for (_, t) in chain.into_iter().rev() {
        deep_merge(&mut merged, t);
    }
    Ok(merged)
}

/// Renders a table as TOML text (for printing the merged config and saving it with a run).
pub fn to_toml_string(table: &Table) -> String {
    toml::to_string_pretty(table).unwrap_or_else(|e| format!("# could not render config: {e}\n"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct Ppo {
        learning_rate: f64,
        clip_param: f64,
        #[serde(default)]
        hidden: Vec<i64>,
    }

    #[derive(Debug, Deserialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct Train {
        name: String,
        ppo: Ppo,
    }

    const TEXT: &str = "name = \"run\"\n[ppo]\nlearning_rate = 0.001\nclip_param = 0.2\n";

    #[test]
    fn unknown_key_names_file_field_and_suggests() {
        let text = "name = \"x\"\n[ppo]\nlearning_rte = 0.001\nclip_param = 0.2\n";
        let err = parse_toml::<Train>(text, Path::new("train.toml"))
            .unwrap_err()
            .to_string();
        assert!(err.starts_with("train.toml: ppo"), "{err}");
        assert!(err.contains("unknown field `learning_rte`"), "{err}");
        assert!(err.contains("did you mean `learning_rate`?"), "{err}");
    }

    #[test]
    fn quoted_key_segments_keep_their_dots() {
        let o = Override::parse(r#"stage.s1.overrides."env.base"="fixed""#).unwrap();
        assert_eq!(o.path, ["stage", "s1", "overrides", "env.base"]);
        assert_eq!(o.value.as_str(), Some("fixed"));
        assert!(Override::parse(r#"a."b=1"#).is_err());
    }

    #[test]
    fn wrong_type_names_the_field() {
        let text = "name = \"x\"\n[ppo]\nlearning_rate = \"fast\"\nclip_param = 0.2\n";
        let err = parse_toml::<Train>(text, Path::new("t.toml"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("ppo.learning_rate"), "{err}");
    }

    #[test]
    fn syntax_error_names_the_line() {
        let err = parse_toml::<Train>("name = \"x\"\n[ppo\n", Path::new("t.toml"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("t.toml: line 2"), "{err}");
    }

    #[test]
    fn overrides_are_typed() {
        let mut t = parse_table(TEXT, Path::new("t.toml")).unwrap();
        let ov: Vec<Override> = ["ppo.learning_rate=1", "ppo.hidden=[512, 256]", "name=other"]
            .iter()
            .map(|s| Override::parse(s).unwrap())
            .collect();
        apply_overrides(&mut t, &ov).unwrap();
        let cfg: Train = from_table(t, Path::new("t.toml")).unwrap();
        assert_eq!(cfg.ppo.learning_rate, 1.0);
        assert_eq!(cfg.ppo.hidden, vec![512, 256]);
        assert_eq!(cfg.name, "other");
    }

    #[test]
    fn mistyped_override_is_caught_with_suggestion() {
        let mut t = parse_table(TEXT, Path::new("t.toml")).unwrap();
        Override::parse("ppo.clip_parm=0.1")
            .unwrap()
            .apply(&mut t)
            .unwrap();
        let err = from_table::<Train>(t, Path::new("t.toml"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("did you mean `clip_param`?"), "{err}");
    }

    #[test]
    fn override_into_array_and_scalar_errors() {
        let mut t = parse_table("a = [1, 2, 3]\nb = 1\n", Path::new("t.toml")).unwrap();
        Override::parse("a.1=7").unwrap().apply(&mut t).unwrap();
        assert_eq!(t["a"].as_array().unwrap()[1].as_integer(), Some(7));
        assert!(Override::parse("a.9=1").unwrap().apply(&mut t).is_err());
        assert!(Override::parse("b.c=1").unwrap().apply(&mut t).is_err());
        // The table survives a failed override.
        assert_eq!(t["b"].as_integer(), Some(1));
        assert!(Override::parse("novalue").is_err());
        assert!(Override::parse("a..b=1").is_err());
    }

    #[test]
    fn cli_args_split() {
        let args = ["train", "task=h1_2_imitate", "ppo.lr=3e-4", "--verbose"].map(String::from);
        let cli = CliArgs::parse(args).unwrap();
        assert_eq!(cli.task.as_deref(), Some("h1_2_imitate"));
        assert_eq!(cli.positional, vec!["train", "--verbose"]);
        assert_eq!(cli.overrides[0].path, vec!["ppo", "lr"]);
        assert_eq!(cli.overrides[0].value.as_float(), Some(3e-4));
    }

    #[test]
    fn take_parsed_values_and_errors() {
        let args = ["threads=2", "frames=abc"].map(String::from);
        let mut cli = CliArgs::parse(args).unwrap();
        assert_eq!(cli.take_parsed::<i32>("threads").unwrap(), Some(2));
        assert_eq!(cli.take_parsed::<i32>("threads").unwrap(), None);
        let e = cli.take_parsed::<usize>("frames").unwrap_err().to_string();
        assert!(e.contains("frames") && e.contains("abc"), "{e}");
    }

    #[test]
    fn deep_merge_and_inherits() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("base.toml"),
            "[ppo]\nlearning_rate = 0.001\nclip_param = 0.2\n",
        )
        .unwrap();
        std::fs::write(
            dir.path().join("child.toml"),
            "inherits = \"base\"\nname = \"c\"\n[ppo]\nclip_param = 0.1\n",
        )
        .unwrap();
        std::fs::write(dir.path().join("loop.toml"), "inherits = \"loop\"\n").unwrap();
        let d = dir.path().to_path_buf();
        let resolve = |n: &str| Some(d.join(format!("{n}.toml"))).filter(|p| p.exists());
        let t = load_with_inherits(&dir.path().join("child.toml"), &resolve).unwrap();
        let cfg: Train = from_table(t, Path::new("child.toml")).unwrap();
        assert_eq!(
            cfg.ppo,
            Ppo {
                learning_rate: 0.001,
                clip_param: 0.1,
                hidden: vec![]
            }
        );
        let err = load_with_inherits(&dir.path().join("loop.toml"), &resolve).unwrap_err();
        assert!(err.to_string().contains("cycle"), "{err}");
    }
}
