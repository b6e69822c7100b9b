"""Telemetry message schemas (protobuf), built as descriptors in code.

This module owns the wire format of everything the processes publish as telemetry and
everything the recorder writes into MCAP: one protobuf file ``pkm_hil/telemetry.proto``
(package ``pkm_hil.telemetry``) whose :data:`FILE_DESCRIPTOR_SET` is embedded in every
MCAP schema record, so Foxglove Studio decodes the recordings without plugins.

Why descriptors in code and not ``protoc``-generated ``*_pb2.py``: no ``protoc`` is
installed on the project machines, and generated code from protobuf ≥ 5 refuses to run
on an older runtime than the generator's, while the project allows ``protobuf>=5``.
A ``FileDescriptorProto`` built here works on every runtime and is the single source of
truth; :func:`proto_source` renders the equivalent ``.proto`` text for readers.

Conventions shared by every sample message: field 1 ``t_ns`` (int64, the sample's cycle
time in integer nanoseconds) and field 2 ``seq`` (uint64, per topic and publisher,
+1 per ``publish`` call, so loss is countable). Units are SI (m, rad, s, N·m).
Pure: protobuf runtime only, no I/O.
"""

from __future__ import annotations

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import Message

PACKAGE = "pkm_hil.telemetry"
FILE_NAME = "pkm_hil/telemetry.proto"

_F = descriptor_pb2.FieldDescriptorProto
_T = {
    "double": _F.TYPE_DOUBLE,
    "int64": _F.TYPE_INT64,
    "uint64": _F.TYPE_UINT64,
    "int32": _F.TYPE_INT32,
    "uint32": _F.TYPE_UINT32,
    "bool": _F.TYPE_BOOL,
    "string": _F.TYPE_STRING,
    "bytes": _F.TYPE_BYTES,
    "fixed64": _F.TYPE_FIXED64,
    "sfixed64": _F.TYPE_SFIXED64,
}

# (name, type, number, repeated, comment); a type not in _T names a message or enum of
# this file. Field numbers are the wire contract: never reuse or renumber one.
_MESSAGES: dict[str, list[tuple[str, str, int, bool, str]]] = {
    "ControllerSample": [
        ("t_ns", "int64", 1, False, "cycle time (SYNC_k), ns"),
        ("seq", "uint64", 2, False, "per-topic sequence number"),
        ("cycle", "uint64", 3, False, "cycle index k"),
        ("q_d", "double", 4, True, "desired joints (m)"),
        ("q", "double", 5, True, "measured joints (m)"),
        ("e", "double", 6, True, "q_d - q (m)"),
        ("e_dot", "double", 7, True, "qdot_d - qdot (m/s)"),
        ("torque", "double", 8, True, "commanded motor torques Γ (N·m)"),
        ("gains", "double", 9, True, "adaptive gains or σ, flattened"),
        ("gain_names", "string", 10, True, "one name per entry of gains"),
        ("supervisor_state", "string", 11, False, "safety supervisor state name"),
        ("qdot", "double", 12, True, "measured joint velocities (m/s)"),
        ("x_d", "double", 13, True, "desired pose x y z φ θ ψ (m, rad), if any"),
        ("x", "double", 14, True, "pose from measured joints by FK (m, rad), if any"),
    ],
    "TimingSample": [
        ("t_ns", "int64", 1, False, "cycle deadline time, ns"),
        ("seq", "uint64", 2, False, "per-topic sequence number"),
        ("cycle", "uint64", 3, False, "cycle index k"),
        ("wake_latency_ns", "int64", 4, False, "actual wake - deadline"),
        ("compute_ns", "int64", 5, False, "controller compute time"),
        ("end_to_end_ns", "int64", 6, False, "SYNC sent -> RPDO sent"),
        ("slack_ns", "int64", 7, False, "time left before the next deadline"),
        ("missed", "bool", 8, False, "the command missed its SYNC"),
    ],
    "DriveState": [
        ("t_ns", "int64", 1, False, "sample time, ns"),
        ("seq", "uint64", 2, False, "per-topic sequence number"),
        ("node_id", "uint32", 3, False, "CANopen node id"),
        ("statusword", "uint32", 4, False, "0x6041"),
        ("mode_display", "int32", 5, False, "0x6061 (10 = CST)"),
        ("torque_actual", "double", 6, False, "0x6077 in N·m"),
        ("position", "double", 7, False, "0x6064 in joint units (m)"),
        ("velocity", "double", 8, False, "0x606C in joint units (m/s)"),
        ("emcy_code", "uint32", 9, False, "last EMCY / 0x603F error code, 0 if none"),
        ("fault", "bool", 10, False, "drive in Fault or Fault Reaction Active"),
        ("state", "string", 11, False, "CiA 402 state name"),
    ],
    "PlantTruth": [
        ("t_ns", "int64", 1, False, "plant time, ns"),
        ("seq", "uint64", 2, False, "per-topic sequence number"),
        ("pose", "double", 3, True, "true pose x y z φ θ ψ (m, rad)"),
        ("twist", "double", 4, True, "true twist v, ω (m/s, rad/s)"),
        ("q", "double", 5, True, "true joints (m)"),
        ("qdot", "double", 6, True, "true joint velocities (m/s)"),
    ],
    "Event": [
        ("t_ns", "int64", 1, False, "event time, ns"),
        ("seq", "uint64", 2, False, "per-topic sequence number"),
        ("kind", "EventKind", 3, False, "what happened"),
        ("text", "string", 4, False, "human-readable detail"),
        ("node", "uint32", 5, False, "node id concerned, 0 if none"),
        ("code", "uint32", 6, False, "EMCY / error / fault code, 0 if none"),
    ],
    "Batch": [
        ("batch_seq", "uint64", 1, False, "per-topic batch counter"),
        ("schema", "string", 2, False, "full name of the sample message type"),
        ("t_ns", "sfixed64", 3, True, "t_ns of each sample (packed)"),
        ("seq", "fixed64", 4, True, "seq of each sample (packed)"),
        ("samples", "bytes", 5, True, "serialized samples, one per entry"),
        ("publisher", "string", 6, False, "publisher name (one sequence space each)"),
    ],
    "TopicStats": [
        ("topic", "string", 1, False, "topic name"),
        ("publisher", "string", 2, False, "publisher name"),
        ("received", "uint64", 3, False, "samples received"),
        ("gaps", "uint64", 4, False, "number of holes in the sequence"),
        ("dropped", "uint64", 5, False, "samples missing in those holes"),
        ("last_seq", "uint64", 6, False, "highest sequence number seen"),
        ("late", "uint64", 7, False, "samples below the expected sequence (dup/reorder)"),
        ("expected", "uint64", 8, False, "samples published (from end of stream), 0 if unknown"),
    ],
    "RecorderStats": [
        ("t_ns", "int64", 1, False, "recorder wall time, ns (time.time_ns)"),
        ("seq", "uint64", 2, False, "per-topic sequence number"),
        ("received", "uint64", 3, False, "samples received, all topics"),
        ("gaps", "uint64", 4, False, "holes in the sequences, all topics"),
        ("dropped", "uint64", 5, False, "samples missing in those holes"),
        ("backlog", "uint64", 6, False, "Zenoh messages waiting in the recorder queue"),
        ("batches", "uint64", 7, False, "Zenoh messages received"),
        ("bytes_written", "uint64", 8, False, "MCAP bytes written so far (all files)"),
        ("topics", "TopicStats", 9, True, "per-topic figures"),
    ],
    "EndOfStream": [
        ("t_ns", "int64", 1, False, "time the publisher closed, ns"),
        ("publisher", "string", 2, False, "publisher name"),
        ("topics", "string", 3, True, "topics of this publisher"),
        ("published", "uint64", 4, True, "samples published per topic (= last seq + 1)"),
        ("dropped_at_source", "uint64", 5, True, "samples the sink itself dropped per topic"),
    ],
}

_ENUMS: dict[str, list[tuple[str, int]]] = {
    "EventKind": [
        ("EVENT_OTHER", 0),
        ("STATE_CHANGE", 1),
        ("TRIP", 2),
        ("FAULT_INJECTED", 3),
        ("EMCY", 4),
        ("DEADLINE_MISS", 5),
        ("RUN_START", 6),
        ("RUN_END", 7),
    ],
}


def _build_file() -> descriptor_pb2.FileDescriptorProto:
    fdp = descriptor_pb2.FileDescriptorProto(name=FILE_NAME, package=PACKAGE, syntax="proto3")
    for ename, values in _ENUMS.items():
        e = fdp.enum_type.add(name=ename)
        for vname, number in values:
            e.value.add(name=vname, number=number)
    for mname, fields in _MESSAGES.items():
        m = fdp.message_type.add(name=mname)
        for fname, ftype, number, repeated, _comment in fields:
            f = m.field.add(name=fname, number=number, json_name=fname)
            f.label = _F.LABEL_REPEATED if repeated else _F.LABEL_OPTIONAL
            if ftype in _T:
                f.type = _T[ftype]
            else:
                f.type = _F.TYPE_ENUM if ftype in _ENUMS else _F.TYPE_MESSAGE
                f.type_name = f".{PACKAGE}.{ftype}"
    return fdp


FILE_DESCRIPTOR: descriptor_pb2.FileDescriptorProto = _build_file()
# A private pool so that importing this module twice (or alongside another project
# defining the same names) cannot clash in the default pool.
POOL = descriptor_pool.DescriptorPool()
POOL.Add(FILE_DESCRIPTOR)
FILE_DESCRIPTOR_SET: bytes = descriptor_pb2.FileDescriptorSet(
    file=[FILE_DESCRIPTOR]
).SerializeToString()


def message_class(name: str) -> type[Message]:
    """The message class of ``name`` (short, e.g. ``"DriveState"``, or fully qualified)."""
    full = name if name.startswith(PACKAGE + ".") else f"{PACKAGE}.{name}"
    short = full[len(PACKAGE) + 1 :]
    if short not in _MESSAGES:
        raise KeyError(f"unknown telemetry message {name!r}; known: {sorted(_MESSAGES)}")
    return message_factory.GetMessageClass(POOL.FindMessageTypeByName(full))


ControllerSample = message_class("ControllerSample")
TimingSample = message_class("TimingSample")
DriveState = message_class("DriveState")
PlantTruth = message_class("PlantTruth")
Event = message_class("Event")
Batch = message_class("Batch")
TopicStats = message_class("TopicStats")
RecorderStats = message_class("RecorderStats")
EndOfStream = message_class("EndOfStream")

# EventKind values by name, for code that builds events (enums, not strings, in code).
EVENT_KIND: dict[str, int] = dict(_ENUMS["EventKind"])

SAMPLE_TYPES: tuple[str, ...] = (
    "ControllerSample",
    "TimingSample",
    "DriveState",
    "PlantTruth",
    "Event",
    "RecorderStats",
)


def full_name(short: str) -> str:
    """Fully qualified protobuf name of a message of this file."""
    return f"{PACKAGE}.{short}"


def proto_source() -> str:
    """The ``.proto`` text equivalent to :data:`FILE_DESCRIPTOR`, for documentation."""
    lines = ['syntax = "proto3";', f"package {PACKAGE};", ""]
    for ename, values in _ENUMS.items():
        lines.append(f"enum {ename} {{")
        lines += [f"  {v} = {n};" for v, n in values]
        lines += ["}", ""]
    for mname, fields in _MESSAGES.items():
        lines.append(f"message {mname} {{")
        for fname, ftype, number, repeated, comment in fields:
            rep = "repeated " if repeated else ""
            lines.append(f"  {rep}{ftype} {fname} = {number};  // {comment}")
        lines += ["}", ""]
    return "\n".join(lines)
