"""Headless Chromium for the viewer tests: found, or installed from Debian's packages.

The tests skip with the reason when neither works (no root, no apt, no registry)."""

from __future__ import annotations

import os
import shutil
import subprocess

# Flags for a closed network and a root user (see the machine notes): no background
# connections, no sandbox, a fresh profile per launch.
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]


def find_or_install_chromium() -> tuple[str | None, str]:
    """(path to chromium, '') or (None, why it is not there)."""
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    if found:
        return found, ""
    if not shutil.which("apt-get"):
        return None, "chromium is not installed and apt-get is not available"
    if hasattr(os, "geteuid") and os.geteuid() != 0:
        return None, "chromium is not installed and installing it needs root (apt-get install chromium)"
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    try:
        subprocess.run(["apt-get", "update", "-qq"], check=True, capture_output=True, timeout=600, env=env)
        subprocess.run(["apt-get", "install", "-y", "-qq", "chromium"], check=True, capture_output=True, timeout=900, env=env)
    except (subprocess.SubprocessError, OSError) as exc:
        return None, f"could not install chromium with apt-get: {exc}"
    found = shutil.which("chromium")
    return (found, "") if found else (None, "apt-get installed chromium but no chromium binary is on PATH")
