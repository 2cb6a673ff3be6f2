"""The checked-in Python bindings match ``schemas/*.proto``, and SPEC.md matches spec.py."""

from __future__ import annotations

from pathlib import Path

from google.protobuf import descriptor_pb2
from grpc_tools import protoc

from mitas_data.episode import codec, spec
from mitas_data.episode.proto import mitas_pb2

ROOT = Path(__file__).resolve().parents[2]


def test_generated_python_matches_proto(tmp_path: Path) -> None:
    out = tmp_path / "set.bin"
    well_known = Path(protoc.__file__).parent / "_proto"
    rc = protoc.main(
        [
            "protoc",
            f"-I{ROOT / 'schemas'}",
            f"-I{well_known}",
            f"--descriptor_set_out={out}",
            "mitas/v1/mitas.proto",
        ]
    )
    assert rc == 0
    compiled = descriptor_pb2.FileDescriptorSet.FromString(out.read_bytes()).file[0]
    for message in compiled.message_type:  # protoc adds json names that gencode leaves out
        for field in message.field:
            field.ClearField("json_name")
    checked_in = descriptor_pb2.FileDescriptorProto()
    mitas_pb2.DESCRIPTOR.CopyToProto(checked_in)
    assert compiled == checked_in


def test_every_schema_has_a_message_type() -> None:
    for stream in spec.STREAMS.values():
        assert codec.MESSAGE_TYPES[stream.schema].DESCRIPTOR.full_name == stream.schema


def test_spec_document_names_every_stream_topic_and_schema() -> None:
    text = (ROOT / "schemas" / "SPEC.md").read_text()
    assert f"`{spec.FORMAT_VERSION}`" in text
    for stream in spec.STREAMS.values():
        for word in (stream.name, stream.topic, stream.schema):
            assert f"`{word}`" in text, word
    for key in spec.EPISODE_KEYS:
        assert f"`{key}`" in text, key
    for key in spec.SENSOR_FIELDS:
        assert f"`<stream>.{key}`" in text, key
    for name in (
        spec.EPISODE_RECORD,
        spec.SENSORS_RECORD,
        spec.CALIBRATION_RECORD,
        spec.OUTCOME_RECORD,
        spec.GELSIGHT_REFERENCE,
        spec.EVETAC_REFERENCE,
    ):
        assert f"`{name}`" in text, name
