"""The numbers the README quotes are tied to runs (docs/numbers.yaml, docs/numbers.py).

``make figures`` checks every quoted phrase against the full-size summaries; here, without
those runs, the checker is shown to catch a wrong number, and every registered phrase is
shown to be still in its document (an edit that rewords one must update the registry).
"""

import importlib.util
import json
import re
import sys
from pathlib import Path

import pytest
import yaml

from vslib.robots import PaperArm

REPO_ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("docs_numbers", REPO_ROOT / "docs" / "numbers.py")
numbers = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = numbers
spec.loader.exec_module(numbers)


def test_every_registered_phrase_is_in_its_document():
    entries = numbers.load_registry()
    assert len(entries) >= 20
    missing = []
    for entry in entries:
        text = numbers.collapse((REPO_ROOT / entry.document).read_text(encoding="utf-8"))
        if not re.search(numbers.pattern(entry), text):
            missing.append(entry.text)
    assert not missing, f"phrases no longer in their document: {missing}"


def test_every_notebook_and_file_named_exists():
    stems = {path.stem for path in (REPO_ROOT / "notebooks").glob("*.ipynb")}
    entries = numbers.load_registry()
    assert {entry.notebook for entry in entries if not entry.from_config} <= stems
    assert all((REPO_ROOT / entry.notebook).is_file() for entry in entries if entry.from_config)


@pytest.fixture
def tiny(tmp_path):
    """A document, a summary and a registry of three phrases, all agreeing."""
    (tmp_path / "doc.md").write_text(
        "The rank is 15 of\n38; the gain 1.5e-4, a quarter (25 %),\n"
        "errors 1.00-1.11 px, t 1.2 s.\n",
        encoding="utf-8",
    )
    summaries = tmp_path / "summaries"
    summaries.mkdir()
    summary = {
        "rank": 15,
        "n": 38,
        "gain": 0.00015043,
        "fraction": 0.2491,
        "errors": [1.1103, 0.9968, 1.0337],
        "stiff": {"t": 1.215},
    }
    (summaries / "01_x.json").write_text(json.dumps(summary), encoding="utf-8")
    registry = tmp_path / "numbers.yaml"
    registry.write_text(
        """
- {in: doc.md, text: "The rank is {r} of {n};", from: 01_x, values: {r: rank, n: n}}
- {in: doc.md, text: "the gain {g}, a quarter ({p} %)", from: 01_x,
   values: {g: "gain:.1e", p: "fraction*100:.0f"}}
- {in: doc.md, text: "errors {lo}-{hi} px, t {t} s", from: 01_x,
   values: {lo: "errors[min]:.2f", hi: "errors[max]:.2f", t: "stiff/t:.1f"}}
""",
        encoding="utf-8",
    )
    return tmp_path, summaries, registry, summary


def test_the_checker_passes_what_agrees(tiny):
    root, summaries, registry, _ = tiny
    entries = numbers.load_registry(registry)
    assert numbers.check(entries, summaries, root=root) == []


def test_the_checker_names_a_number_that_a_run_no_longer_gives(tiny):
    root, summaries, registry, summary = tiny
    summary["rank"] = 17
    (summaries / "01_x.json").write_text(json.dumps(summary), encoding="utf-8")
    (problem,) = numbers.check(numbers.load_registry(registry), summaries, root=root)
    assert "'The rank is 17 of 38;'" in problem and "it reads 'The rank is 15 of 38;'" in problem


def test_the_checker_names_a_missing_key_and_a_missing_summary(tiny):
    root, summaries, registry, summary = tiny
    del summary["stiff"]
    (summaries / "01_x.json").write_text(json.dumps(summary), encoding="utf-8")
    (problem,) = numbers.check(numbers.load_registry(registry), summaries, root=root)
    assert "no 'stiff'" in problem
    (summaries / "01_x.json").unlink()
    problems = numbers.check(numbers.load_registry(registry), summaries, root=root)
    assert len(problems) == 3 and all("no summary" in p for p in problems)


def test_the_registry_refuses_placeholders_without_values(tmp_path):
    registry = tmp_path / "numbers.yaml"
    registry.write_text('- {in: doc.md, text: "rank {r} of {n}", from: 01_x, values: {r: rank}}\n')
    with pytest.raises(ValueError, match="placeholders"):
        numbers.load_registry(registry)


def test_main_exits_non_zero_on_a_disagreement(tiny, capsys, monkeypatch):
    root, summaries, registry, summary = tiny
    monkeypatch.setattr(numbers, "REPO_ROOT", root)
    assert numbers.main([str(summaries), "--registry", str(registry)]) == 0
    summary["n"] = 39
    (summaries / "01_x.json").write_text(json.dumps(summary), encoding="utf-8")
    assert numbers.main([str(summaries), "--registry", str(registry)]) == 1
    assert "1 of 3 quoted numbers disagree" in capsys.readouterr().err


def test_the_settings_the_readme_quotes_agree_with_the_configuration_files():
    # these need no run: every make test checks them (a changed gain must change the prose)
    entries = [entry for entry in numbers.load_registry() if entry.from_config]
    assert len(entries) >= 5
    assert numbers.check(entries, summaries_dir=None) == []


def test_a_configuration_file_source_and_a_reciprocal(tmp_path):
    (tmp_path / "doc.md").write_text("Held at 15 ms, a 1 kHz loop, 3 cm behind.\n")
    (tmp_path / "exp.yaml").write_text(
        "sampling_period: 0.015\njoint_period: 0.001\n"
        "camera:\n  true:\n    translation: [-0.03, 0.0, 0.02]\n"  # YAML 1.1 reads true: as a bool
    )
    registry = tmp_path / "numbers.yaml"
    registry.write_text(
        """
- {in: doc.md, text: "Held at {ms} ms, a {k} kHz loop", from: exp.yaml,
   values: {ms: "sampling_period*1000:.0f", k: "1/joint_period*0.001:.0f"}}
- {in: doc.md, text: "{cm} cm behind", from: exp.yaml,
   values: {cm: "camera/true/translation[0]*-100:.0f"}}
"""
    )
    entries = numbers.load_registry(registry)
    assert all(entry.from_config for entry in entries)
    assert numbers.check(entries, summaries_dir=None, root=tmp_path) == []
    (tmp_path / "exp.yaml").write_text("sampling_period: 0.027\njoint_period: 0.001\n")
    problems = numbers.check(entries, summaries_dir=None, root=tmp_path)
    assert "exp.yaml gives 'Held at 27 ms, a 1 kHz loop'" in problems[0]
    assert "it reads 'Held at 15 ms, a 1 kHz loop'" in problems[0]
    assert "no 'camera'" in problems[1]


def test_the_model_facts_the_readme_quotes_agree_with_the_model_and_the_config():
    # numbers of the arm model (vslib/robots.py) and of the paper's T_hat (the config):
    # no run gives them, so they are checked here, against their sources
    readme = " ".join((REPO_ROOT / "README.md").read_text(encoding="utf-8").split())
    arm = PaperArm()
    assert f"the shoulder height `d1 = {arm.shoulder_height:.2f} m`" in readme
    assert f"on this {sum(arm.masses):.2f} kg arm" in readme
    config = yaml.safe_load((REPO_ROOT / "data/experiments/one_point.yaml").read_text())
    row = config["camera"]["initial_estimate"]["T_ce"][0]
    a, b = abs(row[0]), abs(row[2])
    assert f"`{a:g}^2 + {b:g}^2 = {a * a + b * b:.4f}`" in readme
