"""The browser tests' app and screenshots."""

import contextlib
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

from helpers import free_port
from hulc2_app.ui.app import App, ServeConfig

DEMOS = Path(__file__).parents[2] / "models"


@contextlib.contextmanager
def served_app(folder: Path, demos: tuple[str, ...] = (), **config) -> Iterator[App]:
    """The app on a free port over folder/recordings and folder/models (the named demo models copied in), with the
    low-poly meshes headless Chromium can draw in software (HULC2_VIEW_MESHES overrides); closed afterwards."""
    for name in demos:
        shutil.copytree(DEMOS / name, folder / "models" / name)
    config = {"recordings": str(folder / "recordings"), "models": str(folder / "models"),
              "view_meshes": os.environ.get("HULC2_VIEW_MESHES", "low"), **config}
    app = App(ServeConfig(port=free_port(), **config))
    try:
        yield app
    finally:
        app.close()


def shot(page, name: str, tmp_path: Path) -> None:
    """A screenshot kept with the test's files, and in $HULC2_SCREENSHOTS when set (the README's pictures)."""
    page.screenshot(path=str(tmp_path / f"{name}.png"))
    target = os.environ.get("HULC2_SCREENSHOTS")
    if target:
        page.screenshot(path=str(Path(target) / f"{name}.png"))
