//! The configuration file (TOML). Its `[params]` table sets parameters of the one registry by
//! name, exactly as `--set NAME=VALUE` does; each `[[input]]` table declares a real sensor
//! (see [`crate::inputs`]). Its `[signing]` table holds the MAVLink 2 signing key, as `key`
//! (64 hex digits) or `key_file` (a file holding them). Commented examples are in configs/.

use crate::inputs::{InputError, InputSpec};
use crate::mavlink::signing::SigningKey;
use crate::params::{ParamError, Params};
use std::path::Path;

/// Why a configuration file was refused. Every message names the file.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config '{path}': {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("config '{path}' is not valid TOML: {message}")]
    Syntax { path: String, message: String },
    #[error(
        "config '{path}': unknown section or key '{key}' (known: [params], [[input]], [signing])"
    )]
    UnknownKey { path: String, key: String },
    #[error("config '{path}': {name} must be a number or true/false")]
    NotANumber { path: String, name: String },
    #[error("config '{path}': {source}")]
    Param { path: String, source: ParamError },
    #[error("config '{path}': {source}")]
    Input { path: String, source: InputError },
    #[error("config '{path}': [signing]: {why}")]
    Signing { path: String, why: String },
}

/// A loaded configuration: parameter assignments, each already validated (TOML forbids a name
/// twice, so their order does not matter), and the real sensor inputs in the file's order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Config {
    pub params: Vec<(String, f64)>,
    pub inputs: Vec<InputSpec>,
    /// The MAVLink 2 signing key; `None`: frames are neither signed nor checked.
    pub signing_key: Option<SigningKey>,
}

impl Config {
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: shown.clone(),
            source,
        })?;
        Config::parse(&text, &shown)
    }

    /// Parses configuration text; `path` is only for messages.
    pub fn parse(text: &str, path: &str) -> Result<Config, ConfigError> {
        let table: toml::Table =
            text.parse()
                .map_err(|e: toml::de::Error| ConfigError::Syntax {
                    path: path.to_string(),
                    message: match e.span() {
                        // Where: "duplicate key" alone does not say which.
                        Some(s) => format!(
                            "{} (line {})",
                            e.message(),
                            text[..s.start.min(text.len())].lines().count().max(1)
                        ),
                        None => e.message().to_string(),
                    },
                })?;
        let mut config = Config::default();
        let mut check = Params::default();
        for (key, value) in &table {
            if key == "input" {
                config.inputs = parse_inputs(value).map_err(|source| ConfigError::Input {
                    path: path.to_string(),
                    source,
                })?;
                continue;
            }
            if key == "signing" {
                config.signing_key =
                    Some(
                        parse_signing(value, path).map_err(|why| ConfigError::Signing {
                            path: path.to_string(),
                            why,
                        })?,
                    );
                continue;
            }
            let Some(params) = (key == "params").then(|| value.as_table()).flatten() else {
                return Err(ConfigError::UnknownKey {
                    path: path.to_string(),
                    key: key.clone(),
                });
            };
            for (name, v) in params {
                let number = match v {
                    toml::Value::Float(f) => *f,
                    toml::Value::Integer(i) => *i as f64,
                    toml::Value::Boolean(b) => f64::from(u8::from(*b)),
                    _ => {
                        return Err(ConfigError::NotANumber {
                            path: path.to_string(),
                            name: name.clone(),
                        })
                    }
                };
                check
                    .set(name, number)
                    .map_err(|source| ConfigError::Param {
                        path: path.to_string(),
                        source,
                    })?;
                config.params.push((name.clone(), number));
            }
        }
        Ok(config)
    }
}

/// The `[signing]` table: exactly one of `key` (64 hex digits) and `key_file` (a file holding
/// them, relative to the config file's directory).
fn parse_signing(value: &toml::Value, config_path: &str) -> Result<SigningKey, String> {
    let t = value.as_table().ok_or("write it as a table")?;
    if let Some(k) = t.keys().find(|k| *k != "key" && *k != "key_file") {
        return Err(format!("unknown key '{k}' (known: key, key_file)"));
    }
    match (t.get("key"), t.get("key_file")) {
        (Some(toml::Value::String(hex)), None) => SigningKey::from_hex(hex),
        (None, Some(toml::Value::String(file))) => {
            let base = Path::new(config_path).parent().unwrap_or(Path::new(""));
            let file = base.join(file);
            let text = std::fs::read_to_string(&file)
                .map_err(|e| format!("cannot read key_file '{}': {e}", file.display()))?;
            SigningKey::from_hex(&text).map_err(|e| format!("key_file '{}': {e}", file.display()))
        }
        (Some(_), Some(_)) => Err("give key or key_file, not both".into()),
        (None, None) => Err("give key (64 hex digits) or key_file".into()),
        _ => Err("key and key_file are strings".into()),
    }
}

fn parse_inputs(value: &toml::Value) -> Result<Vec<InputSpec>, InputError> {
    let tables = value.as_array().ok_or_else(|| InputError {
        input: "input".into(),
        why: "write each input as an [[input]] table".into(),
    })?;
    let mut inputs: Vec<InputSpec> = Vec::new();
    for (i, t) in tables.iter().enumerate() {
        let t = t.as_table().ok_or_else(|| InputError {
            input: format!("#{}", i + 1),
            why: "not a table".into(),
        })?;
        let spec = InputSpec::from_toml(i, t)?;
        if inputs.iter().any(|x| x.name == spec.name) {
            return Err(InputError {
                input: spec.name,
                why: "two inputs have this name".into(),
            });
        }
        inputs.push(spec);
    }
    Ok(inputs)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_signing_key_is_read_and_a_bad_one_says_why() {
        let hex = "00112233445566778899aabbccddeeff".repeat(2);
        let c = Config::parse(&format!("[signing]\nkey = \"{hex}\"\n"), "t").unwrap();
        assert_eq!(c.signing_key.unwrap().0[1], 0x11);
        assert!(Config::default().signing_key.is_none());
        for (text, says) in [
            ("[signing]\nkey = \"abcd\"\n", "64 hexadecimal"),
            ("[signing]\n", "give key"),
            ("[signing]\nkye = \"x\"\n", "unknown key 'kye'"),
            (
                "[signing]\nkey_file = \"/nonexistent/k\"\n",
                "cannot read key_file",
            ),
        ] {
            let e = Config::parse(text, "t").unwrap_err().to_string();
            assert!(e.contains(says), "{e}");
        }
    }

    #[test]
    fn reads_numbers_integers_and_flags() {
        let mut c = Config::parse(
            "[params]\nSANS_K1 = 0.2\nSANS_CAL_S = 25\nSANS_ACC_COMP = false\n",
            "t",
        )
        .unwrap();
        c.params.sort_by(|a, b| b.0.cmp(&a.0));
        assert_eq!(
            c.params,
            vec![
                ("SANS_K1".to_string(), 0.2),
                ("SANS_CAL_S".to_string(), 25.0),
                ("SANS_ACC_COMP".to_string(), 0.0)
            ]
        );
    }

    #[test]
    fn names_what_is_wrong() {
        let err = |t: &str| Config::parse(t, "x.toml").unwrap_err().to_string();
        assert!(err("[params]\nSANS_K9 = 1\n").contains("unknown parameter 'SANS_K9'"));
        assert!(err("[params]\nSANS_K1 = 99\n").contains("out of range"));
        assert!(err("[params]\nSANS_K1 = \"fast\"\n").contains("SANS_K1 must be a number"));
        assert!(err("[gains]\nK1 = 1\n").contains("unknown section or key 'gains'"));
        assert!(err("[params\n").contains("not valid TOML"));
    }
}
