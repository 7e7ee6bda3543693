"""The README and docs/ stand alone: their image links resolve, their pictures are not blank,
and they point at nothing outside the repository or at issue numbers."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_image_links_resolve_to_pictures(doc):
    from matplotlib.image import imread

    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", doc.read_text())
    for link in links:
        path = (doc.parent / link).resolve()
        assert path.is_file(), f"{doc.name}: {link} does not exist"
        pixels = imread(path)
        assert pixels.ndim == 3 and float(np.std(pixels[..., :3])) > 0.05, f"{link} is blank"
    if doc.name == "README.md":
        assert len(links) >= 4  # the scene, the opening, Fig. 6 and the axis distance


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_no_pointers_outside_the_repository(doc):
    text = doc.read_text()
    for pattern in (r"shared/", r"issue [0-9]", r"trap [0-9]"):
        assert not re.search(pattern, text, re.IGNORECASE), f"{doc.name}: {pattern}"
