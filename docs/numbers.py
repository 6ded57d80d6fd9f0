"""Check the numbers that the docs quote against the summaries of the runs that make them.

``python docs/numbers.py [SUMMARIES]`` reads ``docs/numbers.yaml`` (each entry: a phrase
of a document with ``{placeholders}``, the notebook whose ``summary.json`` gives the
values, and how each value is formatted), renders every phrase from the summaries in
``SUMMARIES`` (default ``figures/summaries``, where ``make figures`` puts the full-size
runs' summaries) and fails, naming each phrase, where a document does not contain the
rendered text. ``make figures`` runs it after the notebooks, so a number in the README
that a regenerated run no longer gives stops the run instead of going stale.

An entry's ``from`` may also name a configuration file of the repository (a path ending
in ``.yaml``, e.g. ``data/experiments/line.yaml``): the values are then read from that
file, for the settings the prose quotes (a gain, a period, a run count). Those need no
run, so the tests check them on every ``make test``; `check` reads the summaries only for
the entries that name a notebook.

A value is ``key``, ``key:spec`` (a format spec, e.g. ``.2f``), with ``/`` between the
keys of a nested entry and ``[i]`` (or ``[min]``, ``[max]``) for an item of a list, an
optional ``1/`` before the key for the reciprocal (``1/joint_period*0.001:.0f``: a period
in s quoted as a rate in kHz) and an optional ``*factor`` before the spec
(``fraction*100:.0f`` for a percentage). Exponents are written short (``1.5e-4``, not
``1.5e-04``). Whitespace is compared collapsed, so a phrase may wrap anywhere in the
document.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import yaml

HERE = Path(__file__).resolve().parent
REPO_ROOT = HERE.parent
REGISTRY = HERE / "numbers.yaml"
_VALUE = re.compile(
    r"^(?P<reciprocal>1/)?(?P<path>[^*:\[]+)(?:\[(?P<index>-?\d+|min|max)\])?"
    r"(?:\*(?P<factor>[\d.eE+-]+))?(?::(?P<spec>.+))?$"
)
_PLACEHOLDER = re.compile(r"\{(\w+)\}")


class _ConfigLoader(yaml.SafeLoader):
    """YAML without YAML 1.1's booleans, so that the configs' ``true:`` (the true camera,
    the true features) stays the key ``"true"``."""


_ConfigLoader.yaml_implicit_resolvers = {
    first: [(tag, regexp) for tag, regexp in resolvers if tag != "tag:yaml.org,2002:bool"]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}


@dataclass(frozen=True)
class Entry:
    """One quoted phrase: ``text`` in ``document``, its values from ``notebook``."""

    document: str
    text: str
    notebook: str
    values: dict

    def names(self):
        return _PLACEHOLDER.findall(self.text)

    @property
    def from_config(self):
        """True if the values come from a configuration file, not a run's summary."""
        return self.notebook.endswith(".yaml")


def load_registry(path=REGISTRY):
    """The entries of ``docs/numbers.yaml``; refuses an entry whose placeholders and
    values do not match."""
    with Path(path).open(encoding="utf-8") as stream:
        raw = yaml.safe_load(stream) or []
    entries = []
    for number, item in enumerate(raw):
        unknown = set(item) - {"in", "text", "from", "values"}
        if unknown:
            raise ValueError(f"{path}: entry {number}: unknown keys {sorted(unknown)}")
        entry = Entry(item["in"], item["text"], item["from"], dict(item.get("values") or {}))
        if set(entry.names()) != set(entry.values):
            raise ValueError(
                f"{path}: entry {number} ({entry.text!r}): placeholders {sorted(entry.names())}"
                f" but values for {sorted(entry.values)}"
            )
        entries.append(entry)
    return entries


def collapse(text):
    """``text`` with every run of whitespace made one space."""
    return " ".join(text.split())


def value_of(summary, spec):
    """The formatted value ``spec`` (see the module docstring) of ``summary``."""
    match = _VALUE.match(spec)
    if match is None:
        raise ValueError(f"cannot read the value {spec!r}")
    value = summary
    for key in match["path"].split("/"):
        if not isinstance(value, dict) or key not in value:
            raise KeyError(f"no {key!r} (of {match['path']!r}) in its source")
        value = value[key]
    index = match["index"]
    if index in ("min", "max"):
        value = min(value) if index == "min" else max(value)
    elif index is not None:
        value = value[int(index)]
    if value is None:
        raise ValueError(f"{spec!r} is null in the summary")
    if match["reciprocal"]:
        value = 1.0 / value
    if match["factor"] is not None:
        value = value * float(match["factor"])
    return re.sub(r"e([+-])0*(\d)", r"e\1\2", format(value, match["spec"] or "")).replace("e+", "e")


def render(entry, summary):
    """``entry.text`` with its placeholders filled from ``summary``."""
    return entry.text.format(
        **{name: value_of(summary, spec) for name, spec in entry.values.items()}
    )


def pattern(entry):
    """A regular expression that matches ``entry.text`` with any values (collapsed)."""
    parts = _PLACEHOLDER.split(collapse(entry.text))
    # split alternates text and placeholder names
    return "".join(re.escape(part) if i % 2 == 0 else r"\S+?" for i, part in enumerate(parts))


def _read_source(entry, summaries_dir, root):
    """The values of ``entry``: its configuration file (YAML, booleans off) or its
    notebook's summary; raises FileNotFoundError naming the missing file."""
    if entry.from_config:
        path = Path(root) / entry.notebook
        if not path.is_file():
            raise FileNotFoundError(f"no configuration file {path}")
        with path.open(encoding="utf-8") as stream:
            return yaml.load(stream, Loader=_ConfigLoader)
    path = Path(summaries_dir) / f"{entry.notebook}.json"
    if not path.is_file():
        raise FileNotFoundError(f"no summary {path}")
    return json.loads(path.read_text(encoding="utf-8"))


def check(entries, summaries_dir, root=None):
    """The problems (strings) of ``entries`` against the summaries in ``summaries_dir``
    and the configuration files (documents and files read from ``root``, default the
    repository)."""
    root = REPO_ROOT if root is None else root
    sources, documents, problems = {}, {}, []
    for entry in entries:
        if entry.notebook not in sources:
            try:
                sources[entry.notebook] = _read_source(entry, summaries_dir, root)
            except FileNotFoundError as missing:
                problems.append(f"{entry.text!r}: {missing}")
                continue
        if entry.document not in documents:
            documents[entry.document] = collapse((Path(root) / entry.document).read_text("utf-8"))
        try:
            expected = collapse(render(entry, sources[entry.notebook]))
        except (KeyError, ValueError, IndexError, TypeError) as error:
            problems.append(f"{entry.document}: {entry.text!r}: {error}")
            continue
        if expected not in documents[entry.document]:
            found = re.search(pattern(entry), documents[entry.document])
            now = f"it reads {found.group(0)!r}" if found else "the phrase is not there"
            source = entry.notebook if entry.from_config else f"the run of {entry.notebook}"
            problems.append(f"{entry.document}: {source} gives {expected!r}; {now}")
    return problems


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("summaries", nargs="?", default=REPO_ROOT / "figures" / "summaries")
    parser.add_argument("--registry", default=REGISTRY)
    args = parser.parse_args(argv)
    entries = load_registry(args.registry)
    problems = check(entries, args.summaries)
    for problem in problems:
        print(problem, file=sys.stderr)
    if problems:
        print(
            f"{len(problems)} of {len(entries)} quoted numbers disagree with the runs",
            file=sys.stderr,
        )
        return 1
    print(
        f"all {len(entries)} quoted phrases agree with the summaries in {args.summaries}"
        " and with the configuration files"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
