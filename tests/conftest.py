import pytest

from helpers import Processes  # tests/support/, on the path (pyproject.toml: pythonpath)


@pytest.fixture
def processes():
    """``attnplan`` subprocesses of one test, killed at its end."""
    group = Processes()
    yield group
    group.close()


@pytest.fixture(scope="module")
def browser():
    """One headless Chromium per module of viewer tests (module scope: Playwright's event
    loop must be gone before tests that call asyncio.run)."""
    from browser import CHROMIUM_ARGS, find_or_install_chromium

    path, why = find_or_install_chromium()
    if path is None:
        pytest.skip(why)
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("the playwright package is not installed (pip install -e '.[dev]')")
    with sync_playwright() as pw:
        chromium = pw.chromium.launch(executable_path=path, args=CHROMIUM_ARGS)
        yield chromium
        chromium.close()
