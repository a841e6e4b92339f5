"""The documentation site: ``mkdocs build --strict`` passes (every page in the navigation, no broken link), and the
quickstart page's snippets run as written."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
MKDOCS = Path(sys.executable).parent / "mkdocs"
ENV = {**os.environ, "NO_MKDOCS_2_WARNING": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def _build(root: Path, site: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(MKDOCS), "build", "--strict", "-f", str(root / "mkdocs.yml"), "-d", str(site)],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=600,
        env=ENV,
    )


#: markup that mkdocs and mkdocstrings leave as text when nothing renders it: Sphinx/reST roles, literal-block markers,
#: directives and fields (mkdocstrings reads Markdown: cross-references are ``[`name`][dotted.path]``), and attribute
#: lists (``{ width="360" }``) when the ``attr_list`` extension is off
RAW_MARKUP = {
    "reST role": re.compile(r":(?:py:)?(?:class|meth|func|data|mod|attr|exc|obj|ref|doc|term|const):(?:`|<code>)"),
    "attribute list": re.compile(r"\{\s*(?:[:#.][\w-]+|[\w-]+=)[^}<]*\}"),
    "reST literal-block marker": re.compile(r"[^\s:]::</p>"),
    "reST directive": re.compile(r"(?m)^\s*\.\. [a-z-]+::"),
    "reST field": re.compile(r":(?:param|returns?|raises|rtype)\b[^:<]*:"),
}


def raw_markup(page: str) -> list[str]:
    """Each piece of `RAW_MARKUP` in the text of an HTML page (code blocks, scripts and styles left out)."""
    text = re.sub(r"<(pre|script|style)\b.*?</\1>", "", page, flags=re.S)
    return [
        f"{kind}: {text[max(0, m.start() - 40) : m.end() + 20]!r}"
        for kind, pattern in RAW_MARKUP.items()
        for m in pattern.finditer(text)
    ]


def _nav_pages(nav) -> list[str]:
    out = []
    for item in nav:
        value = next(iter(item.values())) if isinstance(item, dict) else item
        out += _nav_pages(value) if isinstance(value, list) else [value]
    return out


def test_the_site_builds_strict_and_every_page_is_in_the_navigation(tmp_path):
    out = _build(REPO, tmp_path / "site")
    assert out.returncode == 0, out.stderr[-3000:]
    config = yaml.load((REPO / "mkdocs.yml").read_text(), Loader=yaml.BaseLoader)
    pages = sorted(str(p.relative_to(REPO / "docs")) for p in (REPO / "docs").rglob("*.md"))
    assert sorted(_nav_pages(config["nav"])) == pages
    assert (tmp_path / "site" / "envs" / "husky_ur5" / "index.html").is_file()
    # each env page's text is its env class's docstring, rendered from the class (not a copy)
    from pico_gym.envs.husky_ur5 import HuskyUR5ReachGraspLiftEnv
    from pico_gym.envs.jaco_dial import JacoDialEnv

    for page, cls in (("husky_ur5", HuskyUR5ReachGraspLiftEnv), ("jaco_dial", JacoDialEnv)):
        html = re.sub(r"<[^>]+>", "", (tmp_path / "site" / "envs" / page / "index.html").read_text())
        first = cls.__doc__.strip().splitlines()[0]
        assert first in html, (page, first)
        assert first not in (REPO / "docs" / "envs" / f"{page}.md").read_text()  # rendered from the class, not copied
    # no markup left raw on any page; the docstrings' cross-references are links (a dangling one fails the strict build)
    pages = {p: p.read_text() for p in (tmp_path / "site").rglob("*.html") if p.name != "404.html"}
    left = {str(p.relative_to(tmp_path / "site")): found for p, text in pages.items() if (found := raw_markup(text))}
    assert left == {}, left
    api = pages[tmp_path / "site" / "reference" / "trainers" / "index.html"]
    assert (
        'href="../trainers_core/#trainers.core.options.ConfigError"' in api
    )  # a docstring's cross-reference, as a link
    for page in (
        "index.html",
        "envs/husky_ur5/index.html",
        "envs/jaco_dial/index.html",
    ):  # the figures are sized, not full width
        assert re.search(r'<img alt="[^"]+" src="[^"]+png" width="\d+"', pages[tmp_path / "site" / page]), page


def test_the_raw_markup_check_finds_what_a_reader_would_see():
    assert raw_markup("<p>see :class:<code>TaskSpec</code> and `collect`</p>")[0].startswith("reST role")
    assert [k.split(":")[0] for k in raw_markup('<p><img src="a.png"> { width=&quot;360&quot; }</p>')] == [
        "attribute list"
    ]
    assert raw_markup("<p>with Gymnasium::</p>")[0].startswith("reST literal-block marker")
    assert raw_markup("<pre><code>`x` {: .y }</code></pre><p>a <a href='#x'>link</a>: fine</p>") == []


def test_a_broken_link_fails_the_build(tmp_path):
    root = tmp_path / "repo"
    shutil.copytree(REPO / "docs", root / "docs")
    for name in ("mkdocs.yml", "pico_gym", "trainers", "results"):
        src = REPO / name
        (root / name).symlink_to(src) if src.is_dir() else shutil.copy(src, root / name)
    (root / "docs" / "install.md").write_text(
        (root / "docs" / "install.md").read_text() + "\nSee [nothing](no_such_page.md).\n"
    )
    out = _build(root, tmp_path / "site")
    assert out.returncode != 0 and "no_such_page.md" in out.stderr


def test_the_quickstart_snippets_run(tmp_path):
    text = (REPO / "docs" / "quickstart.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) >= 4
    script = tmp_path / "quickstart.py"
    script.write_text(
        "\n".join(blocks) + '\nprint("QUICKSTART-OK", summary["test"]["label_accuracy"] >= 0, len(successes))\n'
    )
    out = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=900, env=ENV
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert "QUICKSTART-OK True 3" in out.stdout, out.stdout[-2000:]
    assert (tmp_path / "runs" / "quickstart_pico" / "best.pt").is_file()
