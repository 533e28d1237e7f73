"""The model kinds, one registry, in the Train tab's order: the affordance model (the policy's static encoder comes
from it), the gripper-camera encoder, the policy. The Train tab's form, runs table and curves, the models
folder's lists and choices, and the commands that take a run by default read their kind from here; a new kind
is one ModelKind in its package (training/model_kind.py) and one entry below."""

from __future__ import annotations

from hulc2_app.affordance.runs import MODEL as AFFORDANCE
from hulc2_app.policy.gripper_encoder import MODEL as GRIPPER_ENCODER
from hulc2_app.policy.runs import MODEL as POLICY
from hulc2_app.training.model_kind import ModelKind

MODEL_KINDS: dict[str, ModelKind] = {kind.name: kind for kind in (AFFORDANCE, GRIPPER_ENCODER, POLICY)}
