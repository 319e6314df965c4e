"""MkDocs hook: the config reference page is generated from the config dataclasses and the
strategies' `Params` (es_ray.config.describe / describe_strategy), so it cannot drift from the
code. A page asks for it with the line `<!-- config-reference -->`."""

from __future__ import annotations

import inspect

MARKER = "<!-- config-reference -->"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("<", "&lt;")


def _table(rows) -> list[str]:
    out = ["| key | type | default | what it is |", "|---|---|---|---|"]
    out += [f"| `{r.key}` | {r.type} | `{_cell(r.default)}` | {_cell(r.doc)} |" for r in rows]
    return out


def config_reference() -> str:
    from es_ray import registry
    from es_ray.config import describe, describe_strategy, section_docs

    rows, sections = describe(), section_docs()
    lines = ["## Top level", "", *_table([r for r in rows if "." not in r.key]), ""]
    for name, doc in sections.items():
        lines += [f"## `{name}`", "", doc[0].upper() + doc[1:] + ".", ""]
        lines += _table([r for r in rows if r.key.startswith(f"{name}.")]) + [""]
    lines += ["## Strategy keys (`optimizer.*`)", ""]
    lines += ["Each strategy takes its own keys beside `optimizer.name`; a key it does not take is an error.", ""]
    for name in registry.STRATEGIES.names():
        strategy = registry.STRATEGIES.get(name)
        summary = (inspect.getmodule(strategy).__doc__ or "").strip()
        lines += [f"### `{name}`", "", summary.split("\n")[0], ""] + _table(describe_strategy(name)) + [""]
    lines += ["## Registered names", ""]
    for reg in registry.KINDS:
        entries = ", ".join(f"`{n}` (`{target}`)" for n, target in reg.entries.items())
        lines += [f"- **{reg.kind}** (`{reg.key}`): {entries}"]
    return "\n".join(lines) + "\n"


def on_page_markdown(markdown: str, page, config, files) -> str:
    if MARKER in markdown:
        markdown = markdown.replace(MARKER, config_reference())
    return markdown
