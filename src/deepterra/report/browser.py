"""Open a report in a real browser (headless Chromium) and say what is broken."""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from pathlib import Path

from ..errors import DeepterraError

#: Injected into every report: records page errors and images that failed to decode.
PAGE_CHECK = """<script>
window.__pageErrors = [];
window.addEventListener('error', function (e) {
  window.__pageErrors.push(e.message || ('failed to load ' + ((e.target && e.target.tagName) || 'resource')));
}, true);
window.addEventListener('load', function () {
  var imgs = Array.prototype.slice.call(document.images);
  var broken = imgs.filter(function (i) { return !i.complete || i.naturalWidth === 0; }).length;
  document.body.setAttribute('data-images', imgs.length);
  document.body.setAttribute('data-broken-images', broken);
  document.body.setAttribute('data-page-errors', window.__pageErrors.join(' | '));
  document.body.setAttribute('data-checked', 'yes');
});
</script>"""

FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--virtual-time-budget=5000",
    "--dump-dom",
]


def find_chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


def check_in_browser(html_path: Path) -> dict:
    """``{"images": n, "broken_images": k, "page_errors": [...]}`` as Chromium saw the loaded page."""
    exe = find_chromium()
    if exe is None:
        raise DeepterraError("no Chromium found: install Debian's 'chromium' package to check reports in a browser")
    uri = Path(html_path).resolve().as_uri()
    with tempfile.TemporaryDirectory(prefix="deepterra-chromium-") as profile:
        proc = subprocess.run(
            [exe, *FLAGS, f"--user-data-dir={profile}", uri], capture_output=True, text=True, timeout=180
        )
    body = re.search(r"<body([^>]*)>", proc.stdout)
    attrs = dict(re.findall(r'data-([\w-]+)="([^"]*)"', body.group(1))) if body else {}
    if attrs.get("checked") != "yes":
        raise DeepterraError(
            f"{html_path}: the page did not finish loading in Chromium "
            f"(exit {proc.returncode}: {proc.stderr.strip().splitlines()[-1:] or ''})"
        )
    errors = [e for e in attrs.get("page-errors", "").split(" | ") if e]
    return {"images": int(attrs["images"]), "broken_images": int(attrs["broken-images"]), "page_errors": errors}


if __name__ == "__main__":  # python -m deepterra.report.browser REPORT.html
    import json
    import sys

    seen = check_in_browser(Path(sys.argv[1]))
    print(json.dumps(seen))
    sys.exit(0 if seen["broken_images"] == 0 and not seen["page_errors"] else 1)
