"""MkDocs hook: the runner's figures (``results/<experiment>/*.png``, outside ``docs/``) in the site.

docs/results.md links them as ``../results/...`` (right on GitHub, beside the repository's files); the site serves
them at ``results/...``, so the hook adds them as site files and rewrites those links.
"""

from __future__ import annotations

from pathlib import Path

from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parents[2]


def on_files(files, config):
    for png in sorted((ROOT / "results").glob("*/*.png")):
        files.append(File(str(png.relative_to(ROOT)), str(ROOT), config["site_dir"], config["use_directory_urls"]))
    return files


def on_page_markdown(markdown, page, config, files):
    return markdown.replace("](../results/", "](results/") if page.file.src_uri == "results.md" else markdown
