"""The docs site builds with warnings as errors, its API reference covers every module, and the
citation and changelog files are well formed."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import coopnav_env
from coopnav_env.layers import module_order

if os.environ.get("CI"):  # CI installs the dev extra, so a missing docs toolchain is a failure there, not a skip
    import yaml
else:
    yaml = pytest.importorskip("yaml", reason="the docs extra (pip install -e '.[dev]') brings pyyaml")
ROOT = Path(__file__).resolve().parents[1]
API = ROOT / "docs" / "api"


def documented_modules() -> set[str]:
    return {m for page in API.glob("*.md") for m in re.findall(r"^::: ([\w.]+)", page.read_text(), flags=re.M)}


def project_modules() -> set[str]:
    names = {"coopnav_env" if m == "__init__" else f"coopnav_env.{m}" for m in module_order()}
    names |= {f"coopnav_env.mrclam.{p.stem}" for p in (ROOT / "coopnav_env" / "mrclam").glob("*.py")}
    for package in ("baselines", "training"):
        names |= {f"{package}.{p.stem}" for p in (ROOT / package).glob("*.py")}
    return {n for n in names if not n.endswith(("__init__", "__main__"))} | {"coopnav_env"}


def test_api_reference_covers_every_module() -> None:
    documented, modules = documented_modules(), project_modules()
    assert modules - documented == set(), f"add ::: blocks to docs/api/*.md for {sorted(modules - documented)}"
    assert documented - modules == set(), f"docs/api/*.md names modules that do not exist: {sorted(documented - modules)}"


def test_every_api_page_is_in_the_nav() -> None:
    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text())
    listed = set(re.findall(r"[\w./-]+\.md", str(config["nav"])))
    assert {f"api/{p.name}" for p in API.glob("*.md")} <= listed


def test_mkdocs_strict_build_passes(tmp_path: Path) -> None:
    if not os.environ.get("CI"):
        pytest.importorskip("mkdocstrings_handlers.python", reason="the docs extra is not installed")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT, capture_output=True, text=True, env=env, timeout=300,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert "WARNING" not in result.stderr, result.stderr[-3000:]
    sim_page = (tmp_path / "site" / "api" / "sim" / "index.html").read_text()
    assert 'id="coopnav_env.sim.recording.record_episode"' in sim_page  # docstrings were rendered, not just titles
    assert (tmp_path / "site" / "figures" / "error_fig13.png").exists()


def test_citation_file_names_the_project_and_the_paper() -> None:
    citation = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert citation["cff-version"] == "1.2.0"
    assert citation["version"] == coopnav_env.__version__
    for key in ("message", "title", "authors", "license", "preferred-citation"):
        assert citation[key], key
    paper = citation["preferred-citation"]
    assert paper["title"] == "Navigation Strategies for Cooperative Localization based on a Particle-Filter Approach"
    assert [a["family-names"] for a in paper["authors"]] == ["Gómez Bravo", "Vale", "Ribeiro"]
    assert any(r["title"] == paper["title"] for r in citation["references"])


def test_changelog_follows_keep_a_changelog_and_the_version() -> None:
    text = (ROOT / "CHANGELOG.md").read_text()
    versions = re.findall(r"^## \[([^\]]+)\]", text, flags=re.M)
    assert versions[0] == "Unreleased"
    assert coopnav_env.__version__ in versions
    for heading in re.findall(r"^### (.+)$", text, flags=re.M):
        assert heading in {"Added", "Changed", "Deprecated", "Removed", "Fixed", "Security"}, heading
