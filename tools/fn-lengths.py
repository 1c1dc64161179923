#!/usr/bin/env python3
"""Lengths of Rust functions outside test code, longest first.

Usage: tools/fn-lengths.py [--over N] FILE_OR_DIR...

A function's length is its lines from the `fn` line to its closing brace, the signature
included and the doc comment above it not. Test code is left out: a `#[cfg(test)]` item (a
`mod tests`) and a `#[test]` function. Braces inside strings, raw strings, character literals
and comments are not counted. Exit status 1 when any function is over N lines (default: none
is checked, every function is listed).
"""
import argparse
import os
import re
import signal
import sys


def code_only(text):
    """The text with strings, characters and comments blanked (newlines kept)."""
    out = []
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if text.startswith("//", i):
            j = text.find("\n", i)
            j = n if j < 0 else j
            out.append(" " * (j - i))
            i = j
        elif text.startswith("/*", i):
            depth, j = 1, i + 2
            while j < n and depth:
                if text.startswith("/*", j):
                    depth, j = depth + 1, j + 2
                elif text.startswith("*/", j):
                    depth, j = depth - 1, j + 2
                else:
                    j += 1
            out.append(re.sub(r"[^\n]", " ", text[i:j]))
            i = j
        elif re.match(r'b?r#*"', text[i:i + 20]) and (i == 0 or not (text[i - 1].isalnum() or text[i - 1] == "_")):
            m = re.match(r'b?r(#*)"', text[i:])
            end = '"' + m.group(1)
            j = text.find(end, i + m.end())
            j = n if j < 0 else j + len(end)
            out.append(re.sub(r"[^\n]", " ", text[i:j]))
            i = j
        elif c == '"':
            j = i + 1
            while j < n and text[j] != '"':
                j += 2 if text[j] == "\\" else 1
            out.append(re.sub(r"[^\n]", " ", text[i:j + 1]))
            i = j + 1
        elif c == "'":
            # A character literal ('a', '\n', '\u{1F600}', '{') or a lifetime ('a).
            m = re.match(r"'(\\u\{[0-9a-fA-F]+\}|\\.|[^\\'])'", text[i:])
            if m:
                out.append(" " * m.end())
                i += m.end()
            else:
                out.append(c)
                i += 1
        else:
            out.append(c)
            i += 1
    return "".join(out)


def block_end(code, open_at):
    """Index of the brace closing the one at `open_at`."""
    depth = 0
    for j in range(open_at, len(code)):
        if code[j] == "{":
            depth += 1
        elif code[j] == "}":
            depth -= 1
            if depth == 0:
                return j
    return len(code) - 1


def functions(path):
    text = open(path, encoding="utf-8").read()
    code = code_only(text)
    skip = []  # (start, end) spans of test code
    for m in re.finditer(r"#\[(cfg\(test\)|test)\]", code):
        brace = code.find("{", m.end())
        semi = code.find(";", m.end())
        if brace >= 0 and (semi < 0 or brace < semi):
            skip.append((m.start(), block_end(code, brace)))
    for m in re.finditer(r"\bfn\s+([A-Za-z_][A-Za-z0-9_]*)", code):
        if any(a <= m.start() <= b for a, b in skip):
            continue
        # The body's brace: the first `{` after the signature, unless a `;` ends it first (a
        # trait's declaration).
        depth, j = 0, m.end()
        while j < len(code):
            ch = code[j]
            if ch in "([<":
                depth += 1
            elif ch in ")]>" and depth > 0 and not (ch == ">" and code[j - 1] == "-"):
                depth -= 1
            elif ch == ";" and depth == 0:
                j = -1
                break
            elif ch == "{" and depth == 0:
                break
            j += 1
        if j < 0 or j >= len(code):
            continue
        end = block_end(code, j)
        first = code.count("\n", 0, m.start()) + 1
        last = code.count("\n", 0, end) + 1
        yield (last - first + 1, path, first, m.group(1))


def main(argv):
    parser = argparse.ArgumentParser(
        description="Each Rust function's length in lines, from `fn` to its closing brace, "
        "longest first; test code left out.")
    parser.add_argument("--over", type=int, metavar="N",
                        help="only the functions over N lines; exit 1 if there is one")
    parser.add_argument("paths", nargs="+", help=".rs files or directories")
    args = parser.parse_args(argv)
    over, argv = args.over, args.paths
    files = []
    for a in argv:
        if not os.path.exists(a):
            sys.exit(f"fn-lengths.py: {a}: no such file or directory")
        if os.path.isdir(a):
            for root, _, names in os.walk(a):
                files += [os.path.join(root, f) for f in names if f.endswith(".rs")]
        else:
            files.append(a)
    found = sorted((f for p in sorted(files) for f in functions(p)), reverse=True)
    shown = [f for f in found if over is None or f[0] > over]
    for lines, path, line, name in shown:
        print(f"{lines:5} {path}:{line} {name}")
    return 1 if over is not None and shown else 0


if __name__ == "__main__":
    signal.signal(signal.SIGPIPE, signal.SIG_DFL)  # `| head` is no error
    sys.exit(main(sys.argv[1:]))
