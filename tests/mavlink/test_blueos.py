"""BlueOS: the unit answers the discovery of BlueOS's helper (core/services/helper/main.py: the
<title> of `/`, then `/register_service` as its ServiceMetadata), and blueos/Dockerfile's labels
parse as the BlueOS extensions repository reads them (blueos_repository/extension/extension.py:
the image config's Labels, JSON5 for authors, links, tags, company and permissions). No Docker
daemon runs on the build machines, so the image itself is not built here (docs/web.md, "BlueOS")."""

import json
import re
import tomllib
import urllib.request
from pathlib import Path

import pytest

from browser import free_tcp_port

json5 = pytest.importorskip("json5")

ROOT = Path(__file__).resolve().parents[2]
DOCKERFILE = ROOT / "blueos" / "Dockerfile"
# ServiceMetadata's fields without a default (pydantic: required, str).
REQUIRED_METADATA = ("name", "description", "icon", "company", "version", "webpage", "api")
EXTENSION_TYPES = {"device-integration", "example", "theme", "other", "tool"}


def dockerfile_instructions(text):
    """(instruction, arguments) as Docker's parser splits them: comments dropped, a backslash at
    a line's end joins the next line."""
    out, cur = [], ""
    for line in text.splitlines():
        if not cur and line.lstrip().startswith("#"):
            continue
        if line.endswith("\\"):
            cur += line[:-1]
            continue
        cur += line
        if cur.strip():
            word, _, rest = cur.strip().partition(" ")
            out.append((word.upper(), rest.strip()))
        cur = ""
    return out


def lex_words(s, env):
    """Docker's word lexer for LABEL key=value: single quotes literal, double quotes with
    backslash escapes, ${VAR} and $VAR expanded outside single quotes."""
    words, cur, i, quote, have = [], "", 0, None, False

    def expand(j):
        m = re.match(r"\$\{(\w+)\}|\$(\w+)", s[j:])
        if not m:
            return "$", j + 1
        return env.get(m.group(1) or m.group(2), ""), j + m.end()

    while i < len(s):
        c = s[i]
        if quote == "'":
            if c == "'":
                quote = None
            else:
                cur += c
            i += 1
        elif quote == '"':
            if c == '"':
                quote, i = None, i + 1
            elif c == "\\" and i + 1 < len(s):
                cur, i = cur + s[i + 1], i + 2
            elif c == "$":
                v, i = expand(i)
                cur += v
            else:
                cur, i = cur + c, i + 1
        elif c in "'\"":
            quote, have, i = c, True, i + 1
        elif c.isspace():
            if cur or have:
                words.append(cur)
            cur, have, i = "", False, i + 1
        elif c == "\\" and i + 1 < len(s):
            cur, i = cur + s[i + 1], i + 2
        elif c == "$":
            v, i = expand(i)
            cur += v
        else:
            cur, i = cur + c, i + 1
    assert quote is None, f"unclosed quote in {s!r}"
    if cur or have:
        words.append(cur)
    return words


def labels_of(path):
    env, labels, entrypoint, exposed = {}, {}, None, set()
    for ins, args in dockerfile_instructions(path.read_text()):
        if ins == "FROM":
            env = {}  # ARGs are per stage
        elif ins == "ARG":
            k, _, v = args.partition("=")
            env[k] = v
        elif ins == "LABEL":
            for w in lex_words(args, env):
                k, _, v = w.partition("=")
                labels[k] = v
        elif ins == "ENTRYPOINT":
            entrypoint = json.loads(args)
        elif ins == "EXPOSE":
            exposed |= set(args.split())
    return labels, entrypoint, exposed


def test_the_dockerfile_labels_parse_as_blueos_reads_them():
    labels, entrypoint, exposed = labels_of(DOCKERFILE)
    cargo = tomllib.loads((ROOT / "Cargo.toml").read_text())
    assert labels["version"] == cargo["package"]["version"]
    assert labels["type"] in EXTENSION_TYPES
    tags = json5.loads(labels["tags"])
    # validate_filter_tags keeps lower-case alphanumerics (dashes allowed), at most 10.
    assert tags and len(tags) <= 10 and all(t == t.lower() and t.replace("-", "").isalnum() for t in tags)
    authors = json5.loads(labels["authors"])
    assert authors and all(set(a) == {"name", "email"} for a in authors)
    company = json5.loads(labels["company"])
    assert company["name"] and set(company) <= {"name", "about", "email"}
    links = json5.loads(labels["links"])
    assert links["website"].startswith("https://") and links["support"].startswith("https://")
    assert labels["readme"].startswith("https://") and "{tag}" in labels["readme"]
    perms = json5.loads(labels["permissions"])
    # The web page's port, as the unit is told to serve it, is the one exposed and bound.
    http = entrypoint[entrypoint.index("--http") + 1]
    host, port = http.rsplit(":", 1)
    assert host == "0.0.0.0", "BlueOS's helper only scans servers on 0.0.0.0 or ::"
    assert f"{port}/tcp" in perms["ExposedPorts"] and f"{port}/tcp" in exposed
    assert f"{port}/tcp" in perms["HostConfig"]["PortBindings"]
    assert any(b.endswith(":/data") for b in perms["HostConfig"]["Binds"])
    assert "/data/" in entrypoint[entrypoint.index("--param-file") + 1]
    # A config with the autopilot's sensors: without one `sans run` simulates, which on a real
    # vehicle would be a fake navigation beside the real one.
    config = entrypoint[entrypoint.index("--config") + 1]
    assert config == "/etc/sans/examples/companion.toml"
    assert (ROOT / "configs" / "companion.toml").exists()


def test_the_lexer_reads_quotes_as_docker_does():
    env = {"U": "https://x"}
    assert lex_words("a='{\"k\": \"$U\"}' b=\"{\\\"k\\\": \\\"$U\\\"}\" c=${U}/r", env) == [
        'a={"k": "$U"}',
        'b={"k": "https://x"}',
        "c=https://x/r",
    ]


def test_the_unit_answers_blueos_discovery(tmp_path, unit_factory):
    port = free_tcp_port()
    u = unit_factory("--sim", "auv-survey", "--http", f"127.0.0.1:{port}")
    u.connect()
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as r:
        assert re.search(r"<title>\s*SANS navigation\s*</title>", r.read().decode())
    req = urllib.request.Request(f"http://127.0.0.1:{port}/register_service", headers={"Accept": "application/json"})
    with urllib.request.urlopen(req, timeout=10) as r:
        meta = json.load(r)
    for k in REQUIRED_METADATA:
        assert isinstance(meta[k], str), k
    cargo = tomllib.loads((ROOT / "Cargo.toml").read_text())
    assert meta["version"] == cargo["package"]["version"]
    # The page's own addresses are relative, so it works under BlueOS's /extensionv2/ proxy.
    assert meta["works_in_relative_paths"] is True
    page = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10).read().decode()
    assert not re.search(r"""(fetch\(|EventSource\(|href=)["']/""", page)
