//! The configuration file (TOML). Its `[params]` table sets parameters of the one registry by
//! name, exactly as `--set NAME=VALUE` does; each `[[input]]` table declares a real sensor
//! (see [`crate::inputs`]). Commented examples are in configs/.

use crate::inputs::{InputError, InputSpec};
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
    #[error("config '{path}': unknown section or key '{key}' (known: [params], [[input]])")]
    UnknownKey { path: String, key: String },
    #[error("config '{path}': {name} must be a number or true/false")]
    NotANumber { path: String, name: String },
    #[error("config '{path}': {source}")]
    Param { path: String, source: ParamError },
    #[error("config '{path}': {source}")]
    Input { path: String, source: InputError },
}

/// A loaded configuration: parameter assignments, each already validated (TOML forbids a name
/// twice, so their order does not matter), and the real sensor inputs in the file's order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Config {
    pub params: Vec<(String, f64)>,
    pub inputs: Vec<InputSpec>,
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
