"""report.html in a real browser: headless Chromium (Debian's ``chromium``) loads the page, says which
images loaded, and takes a screenshot. Used by tests/test_report_browser.py and
benchmarks/report_screenshots.py; nothing else in the project needs a browser."""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

CANDIDATES = ("chromium", "chromium-browser", "google-chrome", "chrome")
# as root, on a machine with a closed network: no sandbox, no GPU, no background connections
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--hide-scrollbars", "--allow-file-access-from-files")
MARKER = "rvio2-image-check"

# appended to a copy of the page: after load, list every image with whether it decoded
_CHECK_SCRIPT = """
<script>
window.addEventListener('load', function () {
  var out = [];
  for (var i = 0; i < document.images.length; i++) {
    var im = document.images[i];
    out.push({src: im.getAttribute('src'), ok: im.complete && im.naturalWidth > 0,
              width: im.naturalWidth, height: im.naturalHeight, shown: im.clientWidth});
  }
  var pre = document.createElement('pre');
  pre.id = '%s';
  pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});
</script>
""" % MARKER


def find_chromium() -> str | None:
    """The Chromium executable on PATH (or $CHROMIUM), or None."""
    env = os.environ.get("CHROMIUM")
    if env and shutil.which(env):
        return shutil.which(env)
    for name in CANDIDATES:
        path = shutil.which(name)
        if path:
            return path
    return None


def _run(args: list[str], timeout: float) -> subprocess.CompletedProcess:
    exe = find_chromium()
    if exe is None:
        raise FileNotFoundError("no Chromium on PATH (Debian: apt-get install chromium)")
    with tempfile.TemporaryDirectory(prefix="rvio2-chromium-") as profile:
        return subprocess.run([exe, *FLAGS, f"--user-data-dir={profile}", *args], capture_output=True,
                              text=True, timeout=timeout)


def check_page(html: Path, timeout: float = 90.0, width: int = 1400) -> dict:
    """Load ``html`` (its images relative to its folder) in a window ``width`` px wide and return
    ``{"images": [{src, ok, width, height, shown}], "text": visible text}`` (``shown``: the width the page
    draws the image at, px)."""
    html = Path(html).resolve()
    probe = html.with_name(f".{html.stem}.browsercheck.html")
    page = html.read_text(encoding="utf-8")
    page = page.replace("</body>", _CHECK_SCRIPT + "</body>") if "</body>" in page else page + _CHECK_SCRIPT
    probe.write_text(page, encoding="utf-8")
    try:
        r = _run([f"--window-size={width},3000", "--virtual-time-budget=10000", "--dump-dom", probe.as_uri()], timeout)
    finally:
        probe.unlink(missing_ok=True)
    m = re.search(rf'<pre id="{MARKER}">(.*?)</pre>', r.stdout, flags=re.S)
    if m is None:
        raise RuntimeError(f"{html}: the browser did not run the page's check (exit {r.returncode}): "
                           f"{r.stderr.strip()[-300:]}")
    import html as html_lib

    images = json.loads(html_lib.unescape(m.group(1)))
    body = re.sub(r"<script.*?</script>|<style.*?</style>", " ", r.stdout[:m.start()], flags=re.S)
    text = html_lib.unescape(re.sub(r"\s+", " ", re.sub(r"<[^>]+>", " ", body))).strip()
    return {"images": images, "text": text}


def screenshot(html: Path, png: Path, width: int = 1280, height: int = 4000, timeout: float = 90.0) -> Path:
    """A PNG of the page as the browser draws it (``width`` × ``height`` px)."""
    png = Path(png).resolve()
    png.parent.mkdir(parents=True, exist_ok=True)
    r = _run([f"--window-size={width},{height}", "--virtual-time-budget=10000", f"--screenshot={png}",
              Path(html).resolve().as_uri()], timeout)
    if not png.exists():
        raise RuntimeError(f"{html}: no screenshot (exit {r.returncode}): {r.stderr.strip()[-300:]}")
    return png
