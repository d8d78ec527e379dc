"""Screenshots of report.html pages as headless Chromium draws them (rvio2_gtsam.diagnosis.browser, the same
code as tests/test_report_browser.py), each checked first: every image loaded, the verdict line present.

    python benchmarks/report_screenshots.py NAME=path/to/report.html [...] [--out docs/screenshots]

Writes OUT/NAME.png (1280 px wide, cut below the page's content) and prints the check of each page."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rvio2_gtsam.diagnosis.browser import check_page, screenshot  # noqa: E402

MAX_HEIGHT = 12000


def crop_to_content(png: Path, margin: int = 24) -> None:
    """Cut the white space below the last non-white row; 256-colour palette (a third of the size)."""
    from PIL import Image

    img = Image.open(png).convert("RGB")
    a = np.asarray(img)
    rows = np.flatnonzero((a < 245).any(axis=(1, 2)))
    if rows.size:
        img = img.crop((0, 0, a.shape[1], min(a.shape[0], rows[-1] + margin)))
    img.convert("P", palette=Image.ADAPTIVE, colors=256).save(png, optimize=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("pages", nargs="+", metavar="NAME=REPORT.html")
    ap.add_argument("--out", type=Path, default=Path("docs/screenshots"))
    args = ap.parse_args()
    for item in args.pages:
        name, _, html = item.partition("=")
        html = Path(html)
        r = check_page(html)
        bad = [i["src"] for i in r["images"] if not i["ok"]]
        verdict = "Verdict" in r["text"] or "verdict" in r["text"]
        print(f"{name}: {len(r['images'])} images, {len(bad)} not loaded {bad or ''}; verdict line: {verdict}")
        png = screenshot(html, args.out / f"{name}.png", height=MAX_HEIGHT)
        crop_to_content(png)
        print(f"  wrote {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
