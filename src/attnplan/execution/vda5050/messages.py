"""VDA 5050 2.1 messages: models written from the spec's tables (section 6), checked field by field.

A model is a table of fields: each with its JSON type (the spec's string, uint32, float64,
boolean, enum, object, array) and whether it is required (the spec's italics are optional).
:func:`validate` checks a message against its model and names the first field that is wrong;
both sides call it on every message they send and every one they receive. Unknown fields are
allowed (the spec lets vendors extend messages). The topic layout is :class:`Topics`.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Any

VERSION = "2.1.0"
MAJOR = "v2"
KINDS = ("order", "instantActions", "state", "connection", "visualization", "factsheet")
# QoS and retain flag per topic (6.2, 6.14, 6.15): connection "at least once", all retained
# like the factsheet; everything else best effort.
QOS = {"order": 0, "instantActions": 0, "state": 0, "visualization": 0, "factsheet": 0, "connection": 1}
RETAIN = {"connection": True, "factsheet": True}

_TIMESTAMP = re.compile(r"^\d{4}-\d{2}-\d{2}T\d{2}:\d{2}:\d{2}(\.\d{1,9})?Z$")
_VERSION = re.compile(r"^\d+\.\d+\.\d+$")
_TOPIC_LEVEL = re.compile(r"^[A-Za-z0-9_.:\-]+$")  # 6.3: serial numbers; no / or $ in any level
UINT32 = 2**32 - 1

Publish = tuple[str, dict[str, Any], int, bool]  # what a sans-IO peer asks to publish: topic, message, QoS, retain


class MessageInvalid(ValueError):
    """A message that does not follow its model; the text names the field."""


@dataclass(frozen=True)
class Field:
    """One row of a table: type (str, uint32, float64, int, bool, enum, object, array), whether
    required, and the enum's values, the object's model or the array's item field."""

    type: str
    required: bool = True
    of: Any = None


def S(required: bool = True) -> Field:
    return Field("str", required)


def U(required: bool = True) -> Field:
    return Field("uint32", required)


def N(required: bool = True) -> Field:
    return Field("float64", required)


def B(required: bool = True) -> Field:
    return Field("bool", required)


def E(*values: str, required: bool = True) -> Field:
    return Field("enum", required, values)


def O(model: dict[str, Field], required: bool = True) -> Field:  # noqa: E743 - the spec's "JSON object"
    return Field("object", required, model)


def A(item: Field, required: bool = True) -> Field:
    return Field("array", required, item)


HEADER = {"headerId": U(), "timestamp": Field("timestamp"), "version": Field("version"), "manufacturer": S(), "serialNumber": S()}

ACTION_PARAMETER = {"key": S(), "value": Field("any")}
ACTION = {
    "actionType": S(), "actionId": S(), "actionDescription": S(False), "blockingType": E("NONE", "SOFT", "HARD"),
    "actionParameters": A(O(ACTION_PARAMETER), False),
}
NODE_POSITION = {
    "x": N(), "y": N(), "theta": N(False), "allowedDeviationXY": N(False), "allowedDeviationTheta": N(False),
    "mapId": S(), "mapDescription": S(False),
}
CONTROL_POINT = {"x": N(), "y": N(), "weight": N(False)}
TRAJECTORY = {"degree": N(), "knotVector": A(N()), "controlPoints": A(O(CONTROL_POINT))}
CORRIDOR = {"leftWidth": N(), "rightWidth": N(), "corridorRefPoint": E("KINEMATICCENTER", "CONTOUR", required=False)}
NODE = {
    "nodeId": S(), "sequenceId": U(), "nodeDescription": S(False), "released": B(), "nodePosition": O(NODE_POSITION, False),
    "actions": A(O(ACTION)),
}
EDGE = {
    "edgeId": S(), "sequenceId": U(), "edgeDescription": S(False), "released": B(), "startNodeId": S(), "endNodeId": S(),
    "maxSpeed": N(False), "maxHeight": N(False), "minHeight": N(False), "orientation": N(False),
    "orientationType": E("GLOBAL", "TANGENTIAL", required=False), "direction": S(False), "rotationAllowed": B(False),
    "maxRotationSpeed": N(False), "trajectory": O(TRAJECTORY, False), "length": N(False), "corridor": O(CORRIDOR, False),
    "actions": A(O(ACTION)),
}
AGV_POSITION = {
    "positionInitialized": B(), "localizationScore": N(False), "deviationRange": N(False), "x": N(), "y": N(), "theta": N(),
    "mapId": S(), "mapDescription": S(False),
}
VELOCITY = {"vx": N(False), "vy": N(False), "omega": N(False)}
REFERENCE = {"referenceKey": S(), "referenceValue": S()}
STATE = {
    **HEADER,
    "maps": A(O({"mapId": S(), "mapVersion": S(), "mapDescription": S(False), "mapStatus": E("ENABLED", "DISABLED")}), False),
    "orderId": S(), "orderUpdateId": U(), "zoneSetId": S(False), "lastNodeId": S(), "lastNodeSequenceId": U(),
    "nodeStates": A(O({"nodeId": S(), "sequenceId": U(), "nodeDescription": S(False), "released": B(), "nodePosition": O(NODE_POSITION, False)})),
    "edgeStates": A(O({"edgeId": S(), "sequenceId": U(), "edgeDescription": S(False), "released": B(), "trajectory": O(TRAJECTORY, False)})),
    "agvPosition": O(AGV_POSITION, False), "velocity": O(VELOCITY, False),
    "loads": A(O({"loadId": S(False), "loadType": S(False), "loadPosition": S(False), "weight": N(False)}), False),
    "driving": B(), "paused": B(False), "newBaseRequest": B(False), "distanceSinceLastNode": N(False),
    "actionStates": A(O({
        "actionId": S(), "actionType": S(False), "actionDescription": S(False),
        "actionStatus": E("WAITING", "INITIALIZING", "RUNNING", "PAUSED", "FINISHED", "FAILED"), "resultDescription": S(False),
    })),
    "batteryState": O({"batteryCharge": N(), "batteryVoltage": N(False), "batteryHealth": Field("int", False), "charging": B(), "reach": U(False)}),
    "operatingMode": E("AUTOMATIC", "SEMIAUTOMATIC", "MANUAL", "SERVICE", "TEACHIN"),
    "errors": A(O({
        "errorType": S(), "errorReferences": A(O(REFERENCE), False), "errorDescription": S(False), "errorHint": S(False),
        "errorLevel": E("WARNING", "FATAL"),
    })),
    "information": A(O({"infoType": S(), "infoReferences": A(O(REFERENCE), False), "infoDescription": S(False), "infoLevel": E("DEBUG", "INFO")}), False),
    "safetyState": O({"eStop": E("AUTOACK", "MANUAL", "REMOTE", "NONE"), "fieldViolation": B()}),
}
FACTSHEET = {
    **HEADER,
    "typeSpecification": O({
        "seriesName": S(), "seriesDescription": S(False), "agvKinematic": E("DIFF", "OMNI", "THREEWHEEL"),
        "agvClass": E("FORKLIFT", "CONVEYOR", "TUGGER", "CARRIER"), "maxLoadMass": N(), "localizationTypes": A(S()), "navigationTypes": A(S()),
    }),
    "physicalParameters": O({
        "speedMin": N(), "speedMax": N(), "angularSpeedMin": N(False), "angularSpeedMax": N(False), "accelerationMax": N(),
        "decelerationMax": N(), "heightMin": N(), "heightMax": N(), "width": N(), "length": N(),
    }),
    "protocolLimits": O({"maxStringLens": O({}), "maxArrayLens": O({}), "timing": O({"minOrderInterval": N(), "minStateInterval": N()})}),
    "protocolFeatures": O({
        "optionalParameters": A(O({"parameter": S(), "support": E("SUPPORTED", "REQUIRED"), "description": S(False)})),
        "agvActions": A(O({"actionType": S(), "actionDescription": S(False), "actionScopes": A(E("INSTANT", "NODE", "EDGE"))})),
    }),
    "agvGeometry": O({}),
    "loadSpecification": O({}),
    "vehicleConfig": O({}, False),
}
MODELS: dict[str, dict[str, Field]] = {
    "order": {**HEADER, "orderId": S(), "orderUpdateId": U(), "zoneSetId": S(False), "nodes": A(O(NODE)), "edges": A(O(EDGE))},
    "instantActions": {**HEADER, "actions": A(O(ACTION))},
    "state": STATE,
    "connection": {**HEADER, "connectionState": E("ONLINE", "OFFLINE", "CONNECTIONBROKEN")},
    "visualization": {**HEADER, "agvPosition": O(AGV_POSITION, False), "velocity": O(VELOCITY, False)},
    "factsheet": FACTSHEET,
}


def validate(kind: str, message: Any) -> dict[str, Any]:
    """``message`` if it follows the model of ``kind``; else :class:`MessageInvalid` naming the field."""
    if kind not in MODELS:
        raise MessageInvalid(f"unknown message kind {kind!r}")
    _check_object(MODELS[kind], message, kind)
    return message


def _check_object(model: dict[str, Field], value: Any, path: str) -> None:
    if not isinstance(value, dict):
        raise MessageInvalid(f"{path}: a JSON object is expected, not {_name(value)}")
    for key, spec in model.items():
        if key in value:
            _check(spec, value[key], f"{path}.{key}")
        elif spec.required:
            raise MessageInvalid(f"{path}: required field {key} is missing")


def _check(spec: Field, value: Any, path: str) -> None:
    kind = spec.type
    if kind == "any":
        return
    if kind in ("str", "timestamp", "version"):
        if not isinstance(value, str):
            raise MessageInvalid(f"{path}: a string is expected, not {_name(value)}")
        if kind == "timestamp" and not _TIMESTAMP.match(value):
            raise MessageInvalid(f"{path}: {value!r} is not an ISO 8601 UTC timestamp (YYYY-MM-DDTHH:mm:ss.ffZ)")
        if kind == "version" and not _VERSION.match(value):
            raise MessageInvalid(f"{path}: {value!r} is not a version [Major].[Minor].[Patch]")
    elif kind in ("uint32", "int"):
        if type(value) is not int:  # JSON true/false are no numbers
            raise MessageInvalid(f"{path}: a whole number is expected, not {_name(value)}")
        if kind == "uint32" and not 0 <= value <= UINT32:
            raise MessageInvalid(f"{path}: {value} is not a uint32")
    elif kind == "float64":
        if type(value) not in (int, float) or not math.isfinite(value):
            raise MessageInvalid(f"{path}: a finite number is expected, not {_name(value)}")
    elif kind == "bool":
        if value is not True and value is not False:
            raise MessageInvalid(f"{path}: true or false is expected, not {_name(value)}")
    elif kind == "enum":
        if value not in spec.of:
            raise MessageInvalid(f"{path}: {value!r} is not one of {', '.join(spec.of)}")
    elif kind == "object":
        _check_object(spec.of, value, path)
    elif kind == "array":
        if not isinstance(value, list):
            raise MessageInvalid(f"{path}: an array is expected, not {_name(value)}")
        for i, item in enumerate(value):
            _check(spec.of, item, f"{path}[{i}]")
    else:  # pragma: no cover - a model's own mistake
        raise AssertionError(f"unknown field type {kind}")


def _name(value: Any) -> str:
    return "null" if value is None else type(value).__name__ if not isinstance(value, (str, int, float)) or isinstance(value, bool) else repr(value)


def timestamp(unix: float | None = None) -> str:
    """``unix`` (default: now) as ISO 8601 UTC with milliseconds, e.g. 2026-12-21T10:00:00.000Z."""
    moment = datetime.now(timezone.utc) if unix is None else datetime.fromtimestamp(unix, timezone.utc)
    return moment.strftime("%Y-%m-%dT%H:%M:%S.") + f"{moment.microsecond // 1000:03d}Z"


@dataclass(frozen=True)
class Topics:
    """The topic layout ``interfaceName/majorVersion/manufacturer/serialNumber/topic`` (6.3)."""

    interface_name: str = "uagv"
    manufacturer: str = "attnplan"

    def __post_init__(self) -> None:
        for what, level in (("interface name", self.interface_name), ("manufacturer", self.manufacturer)):
            check_level(level, what)

    def topic(self, serial: str, kind: str) -> str:
        return f"{self.interface_name}/{MAJOR}/{self.manufacturer}/{serial}/{kind}"

    def pattern(self, kind: str) -> str:
        """The subscription to ``kind`` of every AGV of this manufacturer."""
        return self.topic("+", kind)

    def parse(self, topic: str) -> tuple[str, str] | None:
        """(serial number, kind) of one of our topics; None for a foreign one."""
        parts = topic.split("/")
        if len(parts) != 5 or parts[:3] != [self.interface_name, MAJOR, self.manufacturer] or parts[4] not in KINDS:
            return None
        return parts[3], parts[4]

    def header(self, serial: str, header_id: int, unix: float | None = None) -> dict[str, Any]:
        return {"headerId": header_id, "timestamp": timestamp(unix), "version": VERSION, "manufacturer": self.manufacturer, "serialNumber": serial}


def check_level(level: str, what: str) -> str:
    """``level`` if it may stand in a topic (6.3: A-Z a-z 0-9 _ . : -); else ValueError."""
    if not isinstance(level, str) or not _TOPIC_LEVEL.match(level):
        raise ValueError(f"{what} {level!r} cannot be a VDA 5050 topic level: only A-Z a-z 0-9 _ . : - are allowed")
    return level
