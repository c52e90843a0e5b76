//! Dotted keys: how a scene value is named everywhere a value is set, read or checked by
//! name (`--set friction.mu=0.2`, a calibration's `[[parameter]] name`, an ensemble's
//! `[[input]] name`, a posterior's columns, a twin's truth).

use std::fmt;

/// A scene value's name as TOML keys joined by dots (`friction.phi_prime`,
/// `terrain.synthetic.slope_deg`): at least one key, each a TOML bare key (letters, digits,
/// `_`, `-`), as every key of a scene file is.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct DottedKey(String);

/// A parameter override that cannot be applied; the message names the override.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum OverrideError {
    /// The text has no `=`.
    #[error("override `{0}` must look like key=value, e.g. friction.mu=0.2")]
    NotKeyValue(String),
    /// The name is empty, has an empty key between its dots, or a character no scene key has.
    #[error(
        "{0:?} is not a dotted scene name like friction.mu (keys of letters, digits, _ and -, joined by dots)"
    )]
    NotDotted(String),
    /// A part of the dotted key, before its last, names a value that is not a table.
    #[error("`{key}`: `{part}` is not a table")]
    NotATable { key: String, part: String },
}

impl DottedKey {
    /// `name` as a dotted key.
    pub fn parse(name: &str) -> Result<Self, OverrideError> {
        let bare = |p: &str| {
            !p.is_empty()
                && p.chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        };
        if !name.split('.').all(bare) {
            return Err(OverrideError::NotDotted(name.to_string()));
        }
        Ok(Self(name.to_string()))
    }

    /// The name as written, `a.b.c`.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// Its keys, outermost first.
    pub fn parts(&self) -> impl Iterator<Item = &str> {
        self.0.split('.')
    }

    /// The outermost key: the scene file's section (`friction` of `friction.mu`).
    pub fn section(&self) -> &str {
        self.parts().next().unwrap_or_default()
    }

    /// The value the key names in `t`, if there is one.
    pub fn get<'a>(&self, t: &'a toml::Table) -> Option<&'a toml::Value> {
        let mut parts = self.parts();
        let mut v = t.get(parts.next()?)?;
        for p in parts {
            v = v.as_table()?.get(p)?;
        }
        Some(v)
    }

    /// The number the key names in `t` (an integer taken as a float), if there is one.
    pub fn number(&self, t: &toml::Table) -> Option<f64> {
        let v = self.get(t)?;
        v.as_float().or_else(|| v.as_integer().map(|i| i as f64))
    }

    /// Sets the key in `t`, making the tables on the way; whether the key belongs there is
    /// checked when the table is deserialised.
    pub fn set(&self, root: &mut toml::Table, value: toml::Value) -> Result<(), OverrideError> {
        let parts: Vec<&str> = self.parts().collect();
        let (last, tables) = parts.split_last().expect("a dotted key has a key");
        let mut t = root;
        for p in tables {
            t = t
                .entry(p.to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()))
                .as_table_mut()
                .ok_or_else(|| OverrideError::NotATable {
                    key: self.0.clone(),
                    part: p.to_string(),
                })?;
        }
        t.insert(last.to_string(), value);
        Ok(())
    }
}

impl fmt::Display for DottedKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// Parses a `key=value` override (`friction.mu=0.2`); a value that is not TOML is a string.
pub fn parse_override(s: &str) -> Result<(String, toml::Value), OverrideError> {
    let (k, v) = s
        .split_once('=')
        .ok_or_else(|| OverrideError::NotKeyValue(s.to_string()))?;
    let key = DottedKey::parse(k.trim())?;
    let v = v.trim();
    let value = toml::from_str::<toml::Table>(&format!("x = {v}"))
        .ok()
        .and_then(|mut t| t.remove("x"))
        .unwrap_or_else(|| toml::Value::String(v.to_string()));
    Ok((key.0, value))
}

/// Sets the dotted key `key` in a TOML table ([`DottedKey::set`]).
pub fn set_dotted(
    root: &mut toml::Table,
    key: &str,
    value: toml::Value,
) -> Result<(), OverrideError> {
    DottedKey::parse(key)?.set(root, value)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_read_set_and_checked_in_one_place() {
        let k = DottedKey::parse("friction.mu").unwrap();
        assert_eq!(k.as_str(), "friction.mu");
        assert_eq!(k.section(), "friction");
        assert_eq!(k.to_string(), "friction.mu");
        for bad in [
            "",
            ".",
            "friction.",
            ".mu",
            "a..b",
            "  ",
            " friction.mu",
            "friction .mu",
            "a.b=c",
        ] {
            assert_eq!(
                DottedKey::parse(bad),
                Err(OverrideError::NotDotted(bad.to_string())),
                "{bad:?}"
            );
        }
        let mut t: toml::Table = toml::from_str("[friction]\nmu = 1\nlaw = \"coulomb\"").unwrap();
        assert_eq!(k.number(&t), Some(1.0));
        k.set(&mut t, toml::Value::Float(0.25)).unwrap();
        assert_eq!(k.number(&t), Some(0.25));
        let deep = DottedKey::parse("terrain.synthetic.slope_deg").unwrap();
        assert_eq!(deep.get(&t), None);
        deep.set(&mut t, toml::Value::Integer(30)).unwrap();
        assert_eq!(deep.number(&t), Some(30.0));
        let through = DottedKey::parse("friction.law.x").unwrap();
        assert_eq!(
            through.set(&mut t, toml::Value::Integer(1)),
            Err(OverrideError::NotATable {
                key: "friction.law.x".into(),
                part: "law".into()
            })
        );
        assert_eq!(
            parse_override(" friction.mu = 0.2").unwrap(),
            ("friction.mu".to_string(), toml::Value::Float(0.2))
        );
        assert_eq!(
            parse_override("friction..mu=0.2"),
            Err(OverrideError::NotDotted("friction..mu".into()))
        );
        assert!(matches!(
            parse_override("friction.mu"),
            Err(OverrideError::NotKeyValue(_))
        ));
    }
}
