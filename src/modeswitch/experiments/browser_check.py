"""Open the HTML report in a real headless browser and check that every image loads.

A copy of the report gets a small script that, once the page has loaded, counts the images whose
``naturalWidth`` is positive and writes the counts into the DOM; Chromium's ``--dump-dom`` then
prints the rendered DOM and the counts are read back from it.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from pathlib import Path

from modeswitch.errors import ModeswitchError

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome")
_PROBE = """<script>
window.addEventListener('load', () => {
  const imgs = Array.from(document.images);
  const ok = imgs.filter(i => i.complete && i.naturalWidth > 0).length;
  const out = document.createElement('pre');
  out.id = 'modeswitch-probe';
  out.textContent = `images=${imgs.length} loaded=${ok}`;
  document.body.appendChild(out);
});
</script>"""
_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--virtual-time-budget=10000",
)


def find_chromium() -> str | None:
    for name in CHROMIUM_NAMES:
        path = shutil.which(name)
        if path:
            return path
    return None


def check_report_in_browser(
    report: Path, screenshot: Path | None = None, timeout_s: float = 120.0
) -> dict[str, int]:
    """{"images": n, "loaded": m} as Chromium rendered ``report``; optionally a screenshot."""
    browser = find_chromium()
    if browser is None:
        raise ModeswitchError("no Chromium found (apt-get install chromium)")
    with tempfile.TemporaryDirectory() as tmp:
        probe_page = Path(tmp) / "report.html"
        probe_page.write_text(report.read_text().replace("</body>", _PROBE + "</body>"))
        common = [browser, *_FLAGS, f"--user-data-dir={tmp}/profile"]
        dom = subprocess.run(
            [*common, "--dump-dom", probe_page.as_uri()],
            capture_output=True,
            text=True,
            timeout=timeout_s,
        ).stdout
        if screenshot is not None:
            subprocess.run(
                [
                    *common,
                    f"--screenshot={screenshot}",
                    "--window-size=1100,1600",
                    report.resolve().as_uri(),
                ],
                capture_output=True,
                timeout=timeout_s,
            )
    match = re.search(r"images=(\d+) loaded=(\d+)", dom)
    if match is None:
        raise ModeswitchError(f"{report}: the browser did not finish rendering the page")
    return {"images": int(match.group(1)), "loaded": int(match.group(2))}
