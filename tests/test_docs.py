"""
The docs site (docs/conf.py): it builds with warnings as errors, every link inside it leads to a page and an anchor
that exist, and the API page of each algorithm renders in a browser (headless Chromium) with its parameters.

``make test`` builds the site first (``make docs``) and passes it in ``SB3_COURSE_DOCS_HTML``; run alone, the tests
build it into a temporary folder.
"""

import os
import re
import shutil
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"

# each algorithm's API page, the object it documents and parameters its page must list
ALGORITHM_PAGES = {
    "reinforce": ("sb3_course.reinforce.REINFORCE", ["learning_rate", "n_episodes", "reward_to_go", "baseline"]),
    "fqi": ("sb3_course.fqi.FQI", ["learning_rate", "n_iterations", "gradient_steps", "dataset", "collection_policy"]),
    # the tabular three take TabularAlgorithm's constructor: their pages list its parameters (docs/conf.py)
    "qlearning": ("sb3_course.tabular.QLearning", ["learning_rate", "gamma", "exploration_fraction"]),
    "sarsa": ("sb3_course.tabular.SARSA", ["learning_rate", "gamma", "exploration_fraction"]),
    "expected_sarsa": ("sb3_course.tabular.ExpectedSARSA", ["learning_rate", "gamma", "exploration_fraction"]),
    "fqe": ("sb3_course.offline.FQE", ["model", "dataset", "n_iterations", "final_batch_size"]),
}


def sphinx_build(out: Path) -> subprocess.CompletedProcess:
    """``make docs``'s build: nitpicky, warnings as errors."""
    command = [sys.executable, "-m", "sphinx", "-E", "-W", "--keep-going", "-n", "-q", "-b", "html"]
    command += ["-d", str(out / "doctrees"), str(DOCS), str(out / "html")]
    return subprocess.run(command, capture_output=True, text=True, timeout=600, cwd=ROOT)


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    given = os.environ.get("SB3_COURSE_DOCS_HTML")
    if given:  # make test: `make docs` built it just before, with -W
        return ROOT / given
    pytest.importorskip("sphinx", reason="the docs extra is not installed: pip install -e '.[docs]'")
    out = tmp_path_factory.mktemp("docs")
    result = sphinx_build(out)
    assert result.returncode == 0, f"the docs build failed:\n{result.stdout[-3000:]}\n{result.stderr[-6000:]}"
    return out / "html"


def chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path is not None:
            return path
    pytest.skip("headless Chromium is not installed (`make chromium` installs Debian's)")


def run_chromium(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    # root has no sandbox; each run its own profile, so that parallel workers do not share one
    command = [chromium(), "--headless", "--no-sandbox", "--disable-gpu", f"--user-data-dir={tmp_path / 'profile'}", *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=120)


class Links(HTMLParser):
    """The ``href`` / ``src`` of a page and the ``id`` of its elements."""

    def __init__(self) -> None:
        super().__init__()
        self.links: list[str] = []
        self.ids: set[str] = set()

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        for name, value in attrs:
            if value is not None and name in {"href", "src"}:
                self.links.append(value)
            elif value is not None and name == "id":
                self.ids.add(value)


def parse(path: Path) -> Links:
    parser = Links()
    parser.feed(path.read_text(encoding="utf-8"))
    return parser


def test_internal_links(site: Path) -> None:
    """Every link from a page of the site to the site (pages, anchors, the benchmark plots) leads somewhere."""
    pages = {path: parse(path) for path in site.rglob("*.html")}
    broken = []
    for page, parsed in pages.items():
        for link in parsed.links:
            parts = urlsplit(link)
            if parts.scheme or parts.netloc or link == "#":
                continue  # an external link, or the theme's "#"
            target = (page.parent / unquote(parts.path)).resolve() if parts.path else page
            if target.is_dir():
                target = target / "index.html"
            if not target.is_file():
                broken.append(f"{page.relative_to(site)}: {link} (no such file)")
            elif parts.fragment and target.suffix == ".html":
                ids = pages[target].ids if target in pages else parse(target).ids
                if unquote(parts.fragment) not in ids:
                    broken.append(f"{page.relative_to(site)}: {link} (no such anchor)")
    assert not broken, "\n".join(broken)
    # the reference plots of docs/benchmarks.md are part of the site
    images = [link for link in pages[site / "benchmarks.html"].links if link.endswith(".png")]
    assert len(images) >= 8, images


@pytest.mark.parametrize("page", sorted(ALGORITHM_PAGES))
def test_algorithm_page_renders(site: Path, tmp_path: Path, page: str) -> None:
    """The page, as the browser renders it, documents the class with its parameters as a list (not raw reST)."""
    name, parameters = ALGORITHM_PAGES[page]
    result = run_chromium(tmp_path, "--dump-dom", (site / "api" / f"{page}.html").as_uri())
    dom = result.stdout
    assert result.returncode == 0 and "</html>" in dom, result.stderr[-3000:]
    assert f'id="{name}"' in dom, f"{name} is not documented on api/{page}.html"
    assert ":param" not in dom, "a docstring was rendered as text, not as reST"
    missing = [parameter for parameter in parameters if f"<strong>{parameter}</strong>" not in dom]
    assert not missing, f"api/{page}.html lists no {missing}"
    if page == "fqi":
        # the argument's type, not that of the attribute of the same name (``FQI.policy: FQIPolicy | CEMQPolicy``)
        policy = re.search(r"<strong>policy</strong> \((.*?)\) \u2013", dom)
        assert policy is not None and re.sub("<[^>]+>", "", policy.group(1)) == "str | type[BasePolicy]", policy


def test_screenshot(site: Path, tmp_path: Path) -> None:
    """FQI's API page as a person sees it: a picture with the page's text on it, not a blank or error page."""
    matplotlib_image = pytest.importorskip("matplotlib.image")
    shot = tmp_path / "api_fqi.png"
    page = (site / "api" / "fqi.html").as_uri()
    result = run_chromium(tmp_path, "--hide-scrollbars", "--window-size=1280,1600", f"--screenshot={shot}", page)
    assert result.returncode == 0 and shot.is_file(), result.stderr[-3000:]
    pixels = np.asarray(matplotlib_image.imread(shot))
    assert pixels.shape[:2] == (1600, 1280)
    # the theme's dark sidebar, the white page and the text: many colours, dark and light
    colours = np.unique(pixels.reshape(-1, pixels.shape[-1]), axis=0)
    assert len(colours) > 100
    brightness = pixels[..., :3].mean(axis=-1)
    assert brightness.min() < 0.3 and brightness.max() > 0.9
