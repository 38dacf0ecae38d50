"""The documentation site: built by Sphinx with warnings as errors (the gallery's examples executed), then opened
page by page in a real headless Chromium (Debian's), with no console error and every figure rendered.

The build and the browser need the ``docs`` extra and Chromium (``.ci/run`` installs both); without them the
tests are skipped with the reason."""

import http.server
import shutil
import subprocess
import sys
import threading
from functools import partial
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
#: the flags the machine's closed network needs (no background connections, no sandbox as root)
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    pytest.importorskip("sphinx", reason='the docs need the extra: pip install "bilateral[docs]"')
    pytest.importorskip("sphinx_gallery", reason='the docs need the extra: pip install "bilateral[docs]"')
    pytest.importorskip("casadi", reason="the gallery's analysis example needs the analysis extra")
    out = tmp_path_factory.mktemp("site")
    p = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html", str(ROOT / "docs"),
                        str(out)], capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert p.returncode == 0, (p.stdout[-3000:], p.stderr[-3000:])
    return out, p


def test_the_site_builds_without_a_warning_and_runs_the_gallery(site):
    out, p = site
    assert "WARNING" not in p.stderr and "ERROR" not in p.stderr, p.stderr[-3000:]
    examples = sorted((ROOT / "examples").glob("plot_*.py"))
    assert len(examples) >= 4
    for ex in examples:             # each example ran: its page holds its output and its figure
        page = (out / "auto_examples" / f"{ex.stem}.html").read_text()
        assert "sphx-glr-single-img" in page or "sphx-glr-multi-img" in page, ex.stem
    keys = (out / "keys.html").read_text()
    for key in ("k_PD", "watchdog_s", "delay_s", "masses_kg", "null_space_kp_1_s2", "stiffness_N_m"):
        assert key in keys
    assert (out / "api" / "generated" / "bilateral.studies.bench.html").exists()


class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


def _serve(directory: Path):
    handler = partial(_Quiet, directory=str(directory))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


@pytest.mark.skipif(CHROMIUM is None, reason="Chromium (Debian's package chromium) opens the site")
def test_every_page_loads_in_headless_chromium_with_its_figures(site, tmp_path):
    pytest.importorskip("playwright", reason="Playwright drives the browser: pip install playwright")
    from playwright.sync_api import sync_playwright
    out, _ = site
    pages = sorted(str(p.relative_to(out)) for p in out.rglob("*.html") if not p.name.startswith("_"))
    pages = [p for p in pages if not p.startswith(("_modules", "_sources"))]
    assert len(pages) > 30
    server = _serve(out)
    base = f"http://127.0.0.1:{server.server_address[1]}/"
    problems, images = [], 0
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            errors: list = []
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            # (a request the next navigation cancels, the favicon's say, is aborted, not failed)
            page.on("requestfailed", lambda r: None if "ERR_ABORTED" in (r.failure or "") else
                    errors.append(f"failed {r.url}: {r.failure}"))
            for rel in pages:
                errors.clear()
                resp = page.goto(base + rel, wait_until="load")
                if resp is None or resp.status != 200:
                    problems.append(f"{rel}: HTTP {resp.status if resp else 'none'}")
                broken = page.evaluate("""() => Array.from(document.images)
                    .filter(i => !(i.complete && i.naturalWidth > 0)).map(i => i.src)""")
                images += page.evaluate("() => document.images.length")
                problems += [f"{rel}: console: {e}" for e in errors]
                problems += [f"{rel}: image not rendered: {src}" for src in broken]
            page.goto(base + "index.html", wait_until="load")
            shot = tmp_path / "index.png"
            page.screenshot(path=str(shot), full_page=False)
            page.goto(base + "auto_examples/plot_paper_study.html", wait_until="load")
            fig = page.locator("img.sphx-glr-single-img").first
            fig.scroll_into_view_if_needed()
            fig_shot = tmp_path / "figure.png"
            fig.screenshot(path=str(fig_shot))
            browser.close()
    finally:
        server.shutdown()
    assert not problems, problems[:20]
    assert images > 20
    import matplotlib.image as mpimg
    for png in (shot, fig_shot):           # the screenshots show something: not a blank page
        px = mpimg.imread(str(png))[..., :3]
        assert px.shape[0] > 100 and px.shape[1] > 100
        assert float(px.std()) > 0.05, png
        assert len(np.unique((px * 255).astype(int).reshape(-1, 3), axis=0)) > 50, png
