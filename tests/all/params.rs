//! Parameter names in code against the registry: `Params::get` panics on a name that is not
//! registered, so a typo in a literal would only show when that line runs.

use sans::params::{index_of, registry};

/// Names in string literals of src/ that are not parameters, each with why it is there.
const NOT_PARAMETERS: &[(&str, &str)] = &[
    (
        "SANS_DATA",
        "the environment variable of the data directory (src/data.rs)",
    ),
    (
        "SANS_NOPE",
        "a unit test's unknown name in a parameter file (src/param_file.rs)",
    ),
    (
        "SANS_K9",
        "a unit test's unknown name in a config (src/config.rs)",
    ),
    (
        "SANS_CURRENT",
        "a MAVLink message of the dialect, named in help texts",
    ),
    (
        "SANS_FILTER_STATUS",
        "a MAVLink message of the dialect, named in help texts",
    ),
];

/// The contents of every string literal (plain, raw, byte) of Rust source, with its line;
/// comments and character literals skipped.
fn string_literals(src: &str) -> Vec<(usize, String)> {
    let b = src.as_bytes();
    let (mut i, mut line, mut out) = (0, 1, Vec::new());
    let count = |s: &[u8]| s.iter().filter(|c| **c == b'\n').count();
    while i < b.len() {
        match b[i] {
            b'\n' => {
                line += 1;
                i += 1;
            }
            b'/' if b.get(i + 1) == Some(&b'/') => {
                while i < b.len() && b[i] != b'\n' {
                    i += 1;
                }
            }
            b'/' if b.get(i + 1) == Some(&b'*') => {
                let end = src[i + 2..].find("*/").map_or(b.len(), |e| i + 2 + e + 2);
                line += count(&b[i..end]);
                i = end;
            }
            // A character literal ('"', '\'', 'x'); a lifetime ('a) has no closing quote.
            b'\'' => {
                if b.get(i + 1) == Some(&b'\\') {
                    let end = src[i + 3..].find('\'').map_or(b.len(), |e| i + 3 + e + 1);
                    i = end;
                } else if b.get(i + 2) == Some(&b'\'') {
                    i += 3;
                } else {
                    i += 1;
                }
            }
            b'r' if (b.get(i + 1) == Some(&b'"') || b.get(i + 1) == Some(&b'#'))
                && (i == 0 || !(b[i - 1].is_ascii_alphanumeric() || b[i - 1] == b'_')) =>
            {
                let hashes = b[i + 1..].iter().take_while(|c| **c == b'#').count();
                let open = i + 1 + hashes;
                if b.get(open) != Some(&b'"') {
                    i += 1;
                    continue;
                }
                let close = format!("\"{}", "#".repeat(hashes));
                let end = src[open + 1..]
                    .find(&close)
                    .map_or(b.len(), |e| open + 1 + e);
                out.push((line, src[open + 1..end].to_string()));
                line += count(&b[open..end]);
                i = (end + close.len()).min(b.len());
            }
            b'"' => {
                let mut j = i + 1;
                while j < b.len() && b[j] != b'"' {
                    j += if b[j] == b'\\' { 2 } else { 1 };
                }
                let end = j.min(b.len());
                // An escape (`\n`, `\"`) is a word boundary, not part of the next word.
                let mut text = String::new();
                let mut chars = src[i + 1..end].chars();
                while let Some(c) = chars.next() {
                    if c == '\\' {
                        chars.next();
                        text.push(' ');
                    } else {
                        text.push(c);
                    }
                }
                out.push((line, text));
                line += count(&b[i..end]);
                i = end + 1;
            }
            _ => i += 1,
        }
    }
    out
}

/// Every `SANS_…` or `SIM_…` word in a text.
fn names_in(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let b = text.as_bytes();
    let word = |c: u8| c.is_ascii_uppercase() || c.is_ascii_digit() || c == b'_';
    let mut i = 0;
    while i < b.len() {
        let starts = (b[i..].starts_with(b"SANS_") || b[i..].starts_with(b"SIM_"))
            && (i == 0 || !(word(b[i - 1]) || b[i - 1].is_ascii_lowercase()));
        if !starts {
            i += 1;
            continue;
        }
        let end = (i..b.len()).find(|&j| !word(b[j])).unwrap_or(b.len());
        out.push(text[i..end].to_string());
        i = end;
    }
    out
}

/// Whether a name found in a literal is fine: registered, a registered family's prefix
/// (`"SANS_DEV_"` of the deviation table), or listed as no parameter.
fn known(name: &str) -> bool {
    index_of(name).is_some()
        || (name.ends_with('_') && registry().iter().any(|d| d.name.starts_with(name)))
        || NOT_PARAMETERS.iter().any(|(n, _)| *n == name)
}

fn rust_files(dir: &std::path::Path, out: &mut Vec<std::path::PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

#[test]
fn every_name_used_in_code_exists() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = Vec::new();
    rust_files(&root.join("src"), &mut files);
    files.sort();
    let (mut seen, mut unknown) = (0usize, Vec::new());
    for f in &files {
        let src = std::fs::read_to_string(f).unwrap();
        for (line, lit) in string_literals(&src) {
            for name in names_in(&lit) {
                seen += 1;
                if !known(&name) {
                    let shown = f.strip_prefix(root).unwrap_or(f).display();
                    unknown.push(format!("{shown}:{line}: {name}"));
                }
            }
        }
    }
    assert!(
        unknown.is_empty(),
        "names in src/ that `sans params` does not list (a typo panics in Params::get; \
         a name that is no parameter goes in NOT_PARAMETERS with its reason):\n{}",
        unknown.join("\n")
    );
    // The scan finds what it is for: the gains are read by name in the filters.
    assert!(
        seen > 100,
        "only {seen} names found in {} files",
        files.len()
    );
}

#[test]
fn the_scan_sees_names_in_every_kind_of_literal_and_none_in_comments() {
    let src = r####"
        // "SANS_IN_A_COMMENT"
        /* "SANS_IN_A_BLOCK" */
        let a = p.get("SANS_K1");
        let c = '"'; let d = "SANS_K2=1 and SIM_GPS_INT"; let e = '\'';
        let f = r#"SANS_K3 "quoted" SANS_K4"#;
        let g = b"[params]\nSANS_KP = 1\n";
        fn h<'a>(x: &'a str) -> &'a str { "SANS_TYPO" }
        let i = "escaped \" SANS_K5";
    "####;
    let found: Vec<(usize, String)> = string_literals(src)
        .into_iter()
        .flat_map(|(line, l)| names_in(&l).into_iter().map(move |n| (line, n)))
        .collect();
    let names: Vec<&str> = found.iter().map(|(_, n)| n.as_str()).collect();
    assert_eq!(
        names,
        [
            "SANS_K1",
            "SANS_K2",
            "SIM_GPS_INT",
            "SANS_K3",
            "SANS_K4",
            "SANS_KP",
            "SANS_TYPO",
            "SANS_K5"
        ]
    );
    assert_eq!(found[6].0, 8, "the line of SANS_TYPO");
    assert!(!known("SANS_TYPO") && known("SANS_DEV_") && known("SANS_DEV_350"));
    assert!(!known("SANS_DEVX_"), "a prefix no name has");
}
