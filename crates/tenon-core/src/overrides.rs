//! Settings files that name only what they change: a TOML table merged key by key onto a
//! whole configuration (`tenon train --config` onto a preset, `tenon eval --shift` onto the
//! evaluation's cell).

use serde::Serialize;
use serde::de::DeserializeOwned;

/// `base` with the keys of `over` replaced: tables merge key by key, any other value replaces
/// the base's. The result is decoded as `T`, so an unknown key or a value of the wrong type is
/// the error, in the decoder's words (ranges are the caller's to check).
pub fn merged<T: Serialize + DeserializeOwned>(base: &T, over: &toml::Table) -> Result<T, String> {
    merged_in(base, over, "")
}

/// [`merged`] for the table of section `section` (`sim`, `env`): an error names the key's
/// whole section, `in [sim.contact]: unknown field ...`, on one line.
pub fn merged_in<T: Serialize + DeserializeOwned>(
    base: &T,
    over: &toml::Table,
    section: &str,
) -> Result<T, String> {
    fn merge(base: &mut toml::Table, over: &toml::Table) {
        for (k, v) in over {
            match (base.get_mut(k), v) {
                (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
                (_, v) => {
                    base.insert(k.clone(), v.clone());
                }
            }
        }
    }
    let mut table = toml::Table::try_from(base).map_err(|e| format!("encoding the base: {e}"))?;
    merge(&mut table, over);
    table.try_into().map_err(|e: toml::de::Error| {
        // The decoder names the table it was in on a line of its own, "in `contact`".
        let text = e.to_string();
        let inner = text.lines().find_map(|l| {
            l.trim()
                .strip_prefix("in `")
                .and_then(|r| r.strip_suffix('`'))
        });
        let path = match (section, inner) {
            ("", None) => String::new(),
            ("", Some(p)) => p.to_owned(),
            (s, None) => s.to_owned(),
            (s, Some(p)) => format!("{s}.{p}"),
        };
        let msg = e.message().trim();
        if path.is_empty() {
            msg.to_owned()
        } else {
            format!("in [{path}]: {msg}")
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq, Serialize, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Inner {
        a: f64,
        b: u32,
    }

    #[derive(Debug, PartialEq, Serialize, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Outer {
        name: String,
        inner: Inner,
    }

    #[test]
    fn tables_merge_key_by_key_and_unknown_keys_are_errors() {
        let base = Outer {
            name: "x".into(),
            inner: Inner { a: 1.0, b: 2 },
        };
        let over: toml::Table = toml::from_str("[inner]\nb = 5\n").unwrap_or_default();
        let got = merged(&base, &over).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            got,
            Outer {
                name: "x".into(),
                inner: Inner { a: 1.0, b: 5 }
            }
        );
        let typo: toml::Table = toml::from_str("[inner]\nc = 5\n").unwrap_or_default();
        let err = merged(&base, &typo).err().unwrap_or_default();
        assert!(err.starts_with("in [inner]: unknown field `c`"), "{err}");
        assert!(!err.contains('\n'), "{err}");
        let err = merged_in(&base, &typo, "sim").err().unwrap_or_default();
        assert!(
            err.starts_with("in [sim.inner]: unknown field `c`"),
            "{err}"
        );
        let wrong: toml::Table = toml::from_str("name = 3\n").unwrap_or_default();
        assert!(merged(&base, &wrong).is_err());
    }
}
