//! The documentation as a reader meets it: README.md and docs/*.md. Generated pages equal their
//! generator, every relative link leads to a file of the repository (and a `#section` to a
//! heading there), lines are wrapped, and the README's layout names what the tree holds.

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// README.md and every docs/*.md, sorted.
fn pages() -> Vec<PathBuf> {
    let mut v = vec![root().join("README.md")];
    let mut docs: Vec<PathBuf> = std::fs::read_dir(root().join("docs"))
        .expect("docs/ exists")
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "md"))
        .collect();
    docs.sort();
    v.extend(docs);
    v
}

fn read(p: &Path) -> String {
    std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn rel(p: &Path) -> String {
    p.strip_prefix(root()).unwrap_or(p).display().to_string()
}

/// The page's lines outside fenced code blocks, with their numbers (from 1).
fn prose_lines(text: &str) -> Vec<(usize, &str)> {
    let mut fenced = false;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim_start().starts_with("```") {
            fenced = !fenced;
            continue;
        }
        if !fenced {
            out.push((i + 1, line));
        }
    }
    out
}

/// The targets of the page's inline links and images, `[text](target)`, outside code: inline
/// code spans are blanked first, since `a[i](j)` in code is no link. A code span may run on to
/// the next line of its paragraph, never past a blank line.
fn link_targets(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut in_code = false;
    for (n, line) in prose_lines(text) {
        let mut clean = String::with_capacity(line.len());
        if line.trim().is_empty() {
            in_code = false;
        }
        for c in line.chars() {
            if c == '`' {
                in_code = !in_code;
                clean.push(' ');
            } else {
                clean.push(if in_code { ' ' } else { c });
            }
        }
        let mut rest = clean.as_str();
        while let Some(at) = rest.find("](") {
            let after = &rest[at + 2..];
            let Some(end) = after.find(')') else { break };
            let target = after[..end].split_whitespace().next().unwrap_or("");
            out.push((n, target.to_string()));
            rest = &after[end..];
        }
    }
    out
}

/// GitHub's anchor of a heading: lower case, letters, digits, `-` and `_` kept, spaces to `-`,
/// everything else dropped; a repeated anchor gets `-1`, `-2`, ...
fn anchors(text: &str) -> HashSet<String> {
    let mut seen = HashSet::new();
    for (_, line) in prose_lines(text) {
        let Some(title) = line.strip_prefix('#') else {
            continue;
        };
        let title = title.trim_start_matches('#');
        if !title.starts_with(' ') {
            continue;
        }
        let slug: String = title
            .trim()
            .to_lowercase()
            .chars()
            .filter_map(|c| match c {
                ' ' => Some('-'),
                c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
                _ => None,
            })
            .collect();
        let mut candidate = slug.clone();
        let mut k = 0;
        while seen.contains(&candidate) {
            k += 1;
            candidate = format!("{slug}-{k}");
        }
        seen.insert(candidate);
    }
    seen
}

/// The files git tracks, or `None` outside a git checkout (a source tarball): then a link only
/// has to name a file that is there.
fn tracked() -> Option<HashSet<String>> {
    let o = Command::new("git")
        .args(["ls-files", "-z"])
        .current_dir(root())
        .output()
        .ok()?;
    if !o.status.success() {
        return None;
    }
    Some(
        String::from_utf8_lossy(&o.stdout)
            .split('\0')
            .filter(|s| !s.is_empty())
            .map(str::to_string)
            .collect(),
    )
}

#[test]
fn docs_parameters_md_is_what_sans_params_markdown_prints() {
    let o = Command::new(env!("CARGO_BIN_EXE_sans"))
        .args(["params", "--markdown"])
        .output()
        .expect("sans runs");
    assert!(o.status.success());
    let generated = String::from_utf8(o.stdout).unwrap();
    let committed = read(&root().join("docs/parameters.md"));
    assert_eq!(
        generated, committed,
        "docs/parameters.md is stale: regenerate with \
         `cargo run --release -- params --markdown > docs/parameters.md`"
    );
    // Every parameter is a row of it, once.
    for d in sans::params::registry() {
        let row = format!("| `{}` |", d.name);
        assert_eq!(committed.matches(&row).count(), 1, "{}", d.name);
    }
}

#[test]
fn every_relative_link_leads_to_a_file_of_the_repository_and_its_section() {
    let tracked = tracked();
    let mut bad = Vec::new();
    let mut checked = 0;
    for page in pages() {
        let text = read(&page);
        let dir = page.parent().unwrap();
        for (line, target) in link_targets(&text) {
            if target.contains("://") || target.starts_with("mailto:") {
                continue;
            }
            checked += 1;
            let (file, anchor) = match target.split_once('#') {
                Some((f, a)) => (f, Some(a)),
                None => (target.as_str(), None),
            };
            let path = if file.is_empty() {
                page.clone()
            } else {
                dir.join(file)
            };
            let where_ = format!("{}:{line}: ({target})", rel(&page));
            let Ok(path) = path.canonicalize() else {
                bad.push(format!("{where_}: no such file"));
                continue;
            };
            let Ok(inside) = path.strip_prefix(root().canonicalize().unwrap()) else {
                bad.push(format!("{where_}: outside the repository"));
                continue;
            };
            let inside = inside.display().to_string();
            if let Some(t) = &tracked {
                let is_dir = path.is_dir();
                let known = if is_dir {
                    t.iter().any(|f| f.starts_with(&format!("{inside}/")))
                } else {
                    t.contains(&inside)
                };
                if !known {
                    bad.push(format!("{where_}: not committed"));
                    continue;
                }
            }
            if let Some(a) = anchor {
                if path.extension().is_some_and(|x| x == "md") && !anchors(&read(&path)).contains(a)
                {
                    bad.push(format!("{where_}: no heading with the anchor #{a}"));
                }
            }
        }
    }
    assert!(bad.is_empty(), "broken links:\n{}", bad.join("\n"));
    // The pages do link to each other: a parser that found nothing would pass the check above.
    assert!(checked > 50, "only {checked} relative links found");
}

#[test]
fn lines_are_wrapped() {
    // Prose is wrapped near 100 characters; a table row cannot be wrapped in Markdown and a
    // command in a code block is copied whole, so they get more room, but never a page width's
    // worth of one line.
    let mut bad = Vec::new();
    for page in pages() {
        let text = read(&page);
        let prose: HashSet<usize> = prose_lines(&text).iter().map(|(n, _)| *n).collect();
        for (i, line) in text.lines().enumerate() {
            let n = line.chars().count();
            let limit = if !prose.contains(&(i + 1)) {
                160
            } else if line.starts_with('|') {
                400
            } else {
                110
            };
            if n > limit {
                bad.push(format!(
                    "{}:{}: {n} characters (at most {limit})",
                    rel(&page),
                    i + 1
                ));
            }
        }
    }
    assert!(bad.is_empty(), "lines too long:\n{}", bad.join("\n"));
}

/// The README's layout block: the first ```text block under "## Layout".
fn layout_block() -> String {
    let readme = read(&root().join("README.md"));
    let at = readme
        .find("\n## Layout")
        .expect("README has a Layout section");
    let rest = &readme[at..];
    let start = rest.find("```text\n").expect("a text block") + 8;
    let end = rest[start..].find("```").unwrap();
    rest[start..start + end].to_string()
}

#[test]
fn the_readmes_layout_names_every_entry_of_the_tree_and_nothing_else() {
    let block = layout_block();
    // A line without indentation names a top-level `dir/` or file; a line indented by two
    // spaces names one entry of src/ (a file or `dir/`); deeper lines describe.
    let mut named_top = HashSet::new();
    let mut named_src = HashSet::new();
    for line in block.lines() {
        let first = line.split_whitespace().next().unwrap_or("");
        if first.is_empty() {
            continue;
        }
        if !line.starts_with(' ') {
            named_top.insert(first.to_string());
        } else if line.starts_with("  ") && !line.starts_with("   ") {
            named_src.insert(first.to_string());
        }
    }
    let mut bad = Vec::new();
    for name in &named_top {
        if !root().join(name).exists() {
            bad.push(format!("the layout names {name}, which is not in the tree"));
        }
    }
    for name in &named_src {
        if !root().join("src").join(name).exists() {
            bad.push(format!(
                "the layout names src/{name}, which is not in the tree"
            ));
        }
    }
    let tracked = tracked();
    let is_tracked = |p: &str| match &tracked {
        Some(t) => t.iter().any(|f| f == p || f.starts_with(&format!("{p}/"))),
        None => true,
    };
    for entry in std::fs::read_dir(root().join("src")).unwrap() {
        let e = entry.unwrap();
        let mut name = e.file_name().to_string_lossy().into_owned();
        if !is_tracked(&format!("src/{name}")) {
            continue;
        }
        if e.path().is_dir() {
            name.push('/');
        }
        if !named_src.contains(&name) {
            bad.push(format!("src/{name} is not in the README's layout"));
        }
    }
    for entry in std::fs::read_dir(root()).unwrap() {
        let e = entry.unwrap();
        let name = e.file_name().to_string_lossy().into_owned();
        if !e.path().is_dir() || name.starts_with('.') || !is_tracked(&name) {
            continue;
        }
        if !named_top.contains(&format!("{name}/"))
            && !named_top.iter().any(|n| n.starts_with(&format!("{name}/")))
        {
            bad.push(format!("{name}/ is not in the README's layout"));
        }
    }
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

#[test]
fn the_readmes_test_command_is_the_one_ci_runs() {
    let readme = read(&root().join("README.md"));
    let ci = read(&root().join(".ci/run"));
    assert!(ci.contains("exec tools/test-all.sh"), ".ci/run: {ci}");
    // The first code block of the README holds the two commands, as a user copies them.
    let start = readme.find("```sh\n").expect("a sh block") + 6;
    let block = &readme[start..start + readme[start..].find("```").unwrap()];
    let commands: Vec<&str> = block
        .lines()
        .map(|l| l.split('#').next().unwrap().trim())
        .filter(|l| !l.is_empty())
        .collect();
    assert_eq!(
        commands,
        ["cargo run --release -- run", "tools/test-all.sh"]
    );
}

#[test]
fn the_readmes_config_examples_load() {
    // A config a reader copies from the front page must load as written (the full-key example
    // of docs/sensors.md has placeholder values and is configs/sensors.toml's job).
    let readme = read(&root().join("README.md"));
    let mut n = 0;
    for (i, block) in readme.split("```toml\n").skip(1).enumerate() {
        let text = &block[..block.find("```").unwrap()];
        sans::config::Config::parse(text, &format!("README.md toml block {}", i + 1))
            .unwrap_or_else(|e| panic!("{e}"));
        n += 1;
    }
    assert!(n >= 1, "the README shows no config");
}
