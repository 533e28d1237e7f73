"""What a recording contains: topics, their schemas and encodings.

Camera images, calibrations and transforms use Foxglove's standard protobuf schemas, so Foxglove
and Lichtblick show them as they are; the rest are JSON messages with JSON schemas.
"""

from __future__ import annotations

import json

from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from google.protobuf.descriptor_pb2 import FileDescriptorSet

FORMAT_VERSION = "1"  # bump when topics or message layouts change
METADATA_NAME = "hulc2_app"
TIMING_METADATA = "hulc2_app.timing"  # written on close: the frame rate the machine really kept
RECOVERY_METADATA = "hulc2_app.recovery"  # written by recovery: frames kept, frames lost, the problem
PART_SUFFIX = ".mcap.part"  # a recording being written (or left behind by a crash)
FINAL_SUFFIX = ".mcap"
RECOVERING_SUFFIX = ".recovering"  # recovery's new file until it replaces the damaged one

STATIC_IMAGE = "/camera/static/image"
GRIPPER_IMAGE = "/camera/gripper/image"
STATIC_CALIBRATION = "/camera/static/calibration"
GRIPPER_CALIBRATION = "/camera/gripper/calibration"
TF = "/tf"
ROBOT_OBS = "/robot_obs"
SCENE_OBS = "/scene_obs"
ACTION = "/action"
SIM_STATE = "/sim_state"
EVENTS = "/events"

# Frame ids (Foxglove camera frames are optical: x right, y down, z forward).
WORLD_FRAME = "world"
TCP_FRAME = "tcp"
CAMERA_FRAMES = {"static": "static_camera", "gripper": "gripper_camera"}

PROTOBUF_TOPICS = {
    STATIC_IMAGE: CompressedImage,
    GRIPPER_IMAGE: CompressedImage,
    STATIC_CALIBRATION: CameraCalibration,
    GRIPPER_CALIBRATION: CameraCalibration,
    TF: FrameTransforms,
}


def _vector(description: str) -> dict:
    return {"type": "array", "items": {"type": "number"}, "description": description}


_FRAME = {"type": "integer", "description": "frame index in the recording (15 Hz)"}
JSON_SCHEMAS = {
    ROBOT_OBS: ("hulc2.RobotObs", {"type": "object", "properties": {
        "frame": _FRAME, "values": _vector("CALVIN robot_obs (15), names in the channel metadata")}}),
    SCENE_OBS: ("hulc2.SceneObs", {"type": "object", "properties": {
        "frame": _FRAME, "values": _vector("scene_obs (26), names in the channel metadata")}}),
    ACTION: ("hulc2.Action", {"type": "object", "properties": {
        "frame": _FRAME,
        "rel": _vector("relative action in [-1, 1]: dpos x 0.04 m, drot x 0.1 rad, gripper"),
        "abs": _vector("absolute target: TCP position, euler (extrinsic XYZ), gripper"),
        "source": {"type": "string", "enum": ["teleop", "scripted", "agent"]}}}),
    SIM_STATE: ("hulc2.SimState", {"type": "object", "properties": {
        "frame": _FRAME,
        "spec": {"type": "integer", "description": "mjtState bit mask of the vector"},
        "state": {"type": "string", "contentEncoding": "base64", "description": "float64 mj_getState vector"}}}),
    EVENTS: ("hulc2.Event", {"type": "object", "properties": {
        "frame": _FRAME,
        "kind": {"type": "string", "enum": ["gripper_open", "gripper_close", "task"]},
        "task": {"type": "string"},
        "start_frame": {"type": "integer"},
        "end_frame": {"type": "integer"},
        "success": {"type": "boolean"}}}),
}


def file_descriptor_set(message_class) -> bytes:
    """The protobuf schema of a message class with everything it imports (MCAP's protobuf encoding)."""
    fds = FileDescriptorSet()
    seen: set[str] = set()

    def add(file_descriptor) -> None:
        for dependency in file_descriptor.dependencies:
            if dependency.name not in seen:
                add(dependency)
        seen.add(file_descriptor.name)
        file_descriptor.CopyToProto(fds.file.add())

    add(message_class.DESCRIPTOR.file)
    return fds.SerializeToString()


def json_schema_bytes(topic: str) -> bytes:
    return json.dumps(JSON_SCHEMAS[topic][1]).encode()
