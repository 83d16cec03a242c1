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


@pytest.hookimpl(trylast=True)
def pytest_collection_modifyitems(items):
    """Files with slow tests run first, each file's tests still together and in their order (so
    a module's fixtures are set up once): the xdist workers take the long tests early and end on
    quick ones, instead of one worker starting a long test last while the other waits."""
    slow_files = {item.path for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: item.path not in slow_files)
