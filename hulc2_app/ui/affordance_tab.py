"""Affordance tab: what the active model thinks an instruction refers to, on the live or a recorded frame.

The heatmap is laid over the static camera image (or left off, the image with the marks only) with the argmax
(cyan) and, on a labelled recorded frame, the label (yellow); a second instruction is predicted on the same
frame and shown beside the first. The image is sent enlarged (nearest neighbour), so the sidebar shows it
fitted and viser's expand button shows it at full size; the predicted 3D point is a marker in the scene.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np
import viser

from hulc2_app.errors import Hulc2Error
from hulc2_app.ui.controller import AffordanceView, AppController
from hulc2_app.ui.errors import UserError, notify_error
from hulc2_app.ui.images import PREDICTION_COLOR, captioned, code, enlarge, heat_overlay, mark, side_by_side
from hulc2_app.ui.scene_view import as_tuple
from hulc2_app.untrusted import markdown_text
from hulc2_app.wording import figure, plus_minus

SOURCES = ("Live camera", "Recorded frame (Recordings tab)")
FOLLOW_PERIOD_S = 0.5
ENLARGE = 3  # the 200 px camera image as 600 px: what viser's expand button shows


def heat_view(view: AffordanceView, overlay: bool = True) -> np.ndarray:
    """One prediction as an image: the heatmap over the camera image (or the image alone), the label's and the
    argmax's marks, enlarged."""
    image = heat_overlay(view.rgb, view.prediction.heatmap) if overlay else view.rgb
    if view.label is not None:
        image = mark(image, view.label.static_uv, radius=5)
    return enlarge(mark(image, view.prediction.pixel, radius=6, color=PREDICTION_COLOR), ENLARGE)


def compared(views: list[AffordanceView], overlay: bool = True) -> np.ndarray:
    """The predictions side by side, each under its instruction and peak (a single one without a caption)."""
    if len(views) == 1:
        return heat_view(views[0], overlay)
    return side_by_side([captioned(heat_view(v, overlay), f"{v.text} · peak {100 * float(v.prediction.heatmap.max()):.1f}%")
                         for v in views])


def result_text(view: AffordanceView) -> str:
    """The prediction in words: instruction, frame and model, pixel and peak, depth with its uncertainty, 3D
    point, and the label's errors on a labelled recorded frame (the instruction typed and the run's folder name
    as text)."""
    p = view.prediction
    where = "the live camera" if view.frame is None else f"frame {view.frame}"
    lines = [f"**{markdown_text(view.text)}** on {where} · model {code(view.run.name)}",
             f"- pixel (u, v) = ({p.pixel[0]:.0f}, {p.pixel[1]:.0f}) · peak {100 * float(p.heatmap.max()):.2f}%",
             f"- depth {plus_minus(100 * p.depth, 100 * p.sigma, 'cm')}",
             f"- point ({p.world[0]:.3f}, {p.world[1]:.3f}, {p.world[2]:.3f}) m"]
    if view.label is not None:
        lines.append(f"- label (yellow) ({view.label.static_uv[0]:.0f}, {view.label.static_uv[1]:.0f}), "
                     f"depth {100 * view.label.depth:.1f} cm: off by {view.label_error_px:.1f} px, "
                     f"{figure(100 * abs(p.depth - view.label.depth))} cm")
    elif view.frame is not None:
        lines.append("- no label on this frame (labels are in annotated windows before a grasp or press)")
    if view.frame is not None:
        lines.append("- the 3D view shows the live scene, not the recorded one")
    warning = p.flat_warning()
    if warning:
        lines.append(f"- **Warning:** {warning}")
    return "\n".join(lines)


class AffordanceTab:
    def __init__(self, server: viser.ViserServer, controller: AppController,
                 recorded_frame: Callable[[], int | None]) -> None:
        """recorded_frame: the frame the Recordings tab shows (None when no recording is open)."""
        self.server = server
        self.controller = controller
        self.recorded_frame = recorded_frame
        self.source = server.gui.add_dropdown("Frame", options=SOURCES, initial_value=SOURCES[0])
        self.text = server.gui.add_text("Instruction", initial_value="lift the red block")
        self.text.on_update(lambda event: self._predict(event.client, quiet=True))
        self.compare = server.gui.add_text("Compare with", initial_value="",
                                           hint="a second instruction on the same frame, shown beside the first")
        self.compare.on_update(lambda event: self._predict(event.client, quiet=True))
        self.predict_button = server.gui.add_button("Predict", color="blue")
        self.predict_button.on_click(lambda event: self._predict(event.client))
        self.follow = server.gui.add_checkbox("Follow the live camera (2 Hz)", initial_value=False)
        self.follow.on_update(lambda event: self._follow_changed())
        self.overlay = server.gui.add_checkbox("Heatmap over the image", initial_value=True,
                                               hint="off: the camera image with the argmax (and label) marks only")
        self.overlay.on_update(lambda event: self._redraw())
        # PNG: exact pixels (sharp cells and marks), and smaller than a JPEG of the enlarged image
        self.image = server.gui.add_image(np.zeros((200, 200, 3), np.uint8), format="png",
                                          label="heatmap on the static camera (expand for the full size)")
        self.result = server.gui.add_markdown("Type an instruction and press Predict.")
        self.marker = server.scene.add_icosphere("/affordance/prediction", radius=0.015, color=PREDICTION_COLOR,
                                                 visible=False)
        self.label_marker = server.scene.add_icosphere("/affordance/label", radius=0.012, color=(255, 230, 0),
                                                       visible=False)
        self.views: list[AffordanceView] = []
        self._stop_follow = threading.Event()

    @property
    def view(self) -> AffordanceView | None:
        """The prediction for the instruction (the first of those shown)."""
        return self.views[0] if self.views else None

    def _texts(self) -> list[str]:
        return [self.text.value] + ([self.compare.value] if self.compare.value.strip() else [])

    def _frame(self) -> int | None:
        if self.source.value == SOURCES[0]:
            return None
        frame = self.recorded_frame()
        if frame is None:
            raise UserError("open a recording in the Recordings tab first (or choose the live camera)")
        return frame

    def _predict(self, client, quiet: bool = False) -> None:
        """quiet: a text edit, not a button press; problems show in the result line, not as pop-ups. While it
        predicts the line says so and the button waits (the first prediction loads the model and the sentence
        encoder: seconds to a minute on a CPU)."""
        shown = self.result.content
        self.result.content = "Predicting ... (the first prediction loads the model and the sentence encoder)"
        self.predict_button.disabled = True
        try:
            views = self.controller.predict_affordances(self._texts(), self._frame())
        except Hulc2Error as exc:
            if quiet:
                self.result.content = f"**Cannot predict:** {markdown_text(exc)}"
            else:
                self.result.content = shown
                notify_error(client, exc)
            return
        finally:
            self.predict_button.disabled = False
        self.show(*views)

    def show(self, *views: AffordanceView) -> None:
        """The predictions (one per instruction, on one frame) in the image, the text and the scene."""
        view, p = views[0], views[0].prediction
        self.views = list(views)
        self._redraw()
        self.result.content = "\n\n".join(result_text(v) for v in views)
        self.marker.position = as_tuple(p.world)
        self.marker.visible = True
        if view.label is not None:
            self.label_marker.position = as_tuple(view.label.world)
        self.label_marker.visible = view.label is not None

    def _redraw(self) -> None:
        views = self.views
        if views:
            self.image.image = compared(views, self.overlay.value)

    def _follow_changed(self) -> None:
        self._stop_follow.set()
        if self.follow.value:
            self.source.value = SOURCES[0]
            self._stop_follow = threading.Event()
            threading.Thread(target=self._follow, args=(self._stop_follow,), daemon=True).start()

    def _follow(self, stop: threading.Event) -> None:
        while not stop.wait(FOLLOW_PERIOD_S):
            try:
                self.show(*self.controller.predict_affordances(self._texts(), None))
            except Hulc2Error as exc:
                self.result.content = f"**Cannot predict:** {markdown_text(exc)}"
                stop.wait(2.0)

    def close(self) -> None:
        self._stop_follow.set()
