"""Tests of the VDA 5050 2.0.0 JSON schemas in tests/data/vda5050/ themselves.

Each message kind has one hand-written valid example following the spec's semantics; the
required/optional field lists below are transcribed from the spec's tables independently of the
schema files, so removing a required field must fail and removing an optional one must pass.
"""

from __future__ import annotations

import copy
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from vda5050_schema import SCHEMAS, check_message, errors

TS = "2026-12-21T10:00:00.000Z"


def header(header_id: int = 1) -> dict:
    return {
        "headerId": header_id,
        "timestamp": TS,
        "version": "2.0.0",
        "manufacturer": "RobotCompany",
        "serialNumber": "agv-0001",
    }


# ---- valid examples ---------------------------------------------------------------------------


def order_example() -> dict:
    """Base n1 -e1-> n2, horizon -e2-> n3; sequenceIds 0..4 over nodes and edges (6.6.2)."""
    return {
        **header(7),
        "orderId": "order-1234",
        "orderUpdateId": 0,
        "zoneSetId": "zones-A",
        "nodes": [
            {
                "nodeId": "n1",
                "sequenceId": 0,
                "nodeDescription": "start",
                "released": True,
                "nodePosition": {
                    "x": 1.0,
                    "y": 2.5,
                    "theta": 0.0,
                    "allowedDeviationXY": 0.1,
                    "allowedDeviationTheta": 0.2,
                    "mapId": "hall-1",
                    "mapDescription": "ground floor",
                },
                "actions": [
                    {
                        "actionType": "pick",
                        "actionId": "a-pick-1",
                        "actionDescription": "pick pallet",
                        "blockingType": "HARD",
                        "actionParameters": [
                            {"key": "stationType", "value": "floor"},
                            {"key": "loadType", "value": "EPAL"},
                            {"key": "height", "value": 0.0},
                        ],
                    }
                ],
            },
            {
                "nodeId": "n2",
                "sequenceId": 2,
                "released": True,
                "nodePosition": {"x": 5.0, "y": 2.5, "mapId": "hall-1"},
                "actions": [],
            },
            {"nodeId": "n3", "sequenceId": 4, "released": False, "actions": []},
        ],
        "edges": [
            {
                "edgeId": "e1",
                "sequenceId": 1,
                "edgeDescription": "aisle",
                "released": True,
                "startNodeId": "n1",
                "endNodeId": "n2",
                "maxSpeed": 1.5,
                "maxHeight": 2.0,
                "minHeight": 0.1,
                "orientation": math.pi / 2,
                "orientationType": "TANGENTIAL",
                "direction": "LEFT",
                "rotationAllowed": False,
                "maxRotationSpeed": 0.5,
                "trajectory": {
                    "degree": 1.0,
                    "knotVector": [0.0, 0.0, 1.0, 1.0],
                    "controlPoints": [{"x": 1.0, "y": 2.5, "weight": 1.0}, {"x": 5.0, "y": 2.5}],
                },
                "length": 4.0,
                "actions": [
                    {"actionType": "activateWarningLights", "actionId": "a-w", "blockingType": "NONE"}
                ],
            },
            {
                "edgeId": "e2",
                "sequenceId": 3,
                "released": False,
                "startNodeId": "n2",
                "endNodeId": "n3",
                "actions": [],
            },
        ],
    }


def instant_actions_example() -> dict:
    return {
        **header(3),
        "actions": [
            {"actionType": "startPause", "actionId": "ia-1", "blockingType": "HARD"},
            {
                "actionType": "initPosition",
                "actionId": "ia-2",
                "actionDescription": "relocalize",
                "blockingType": "HARD",
                "actionParameters": [
                    {"key": "x", "value": 1.0},
                    {"key": "y", "value": 2.0},
                    {"key": "theta", "value": -1.57},
                    {"key": "mapId", "value": "hall-1"},
                    {"key": "lastNodeId", "value": "n1"},
                ],
            },
            {"actionType": "cancelOrder", "actionId": "ia-3", "blockingType": "NONE"},
        ],
    }


def state_example() -> dict:
    """On edge e1 of order_example(): n1 traversed, n2/n3 and e1/e2 still to go (6.10.2)."""
    return {
        **header(42),
        "orderId": "order-1234",
        "orderUpdateId": 0,
        "zoneSetId": "zones-A",
        "lastNodeId": "n1",
        "lastNodeSequenceId": 0,
        "nodeStates": [
            {
                "nodeId": "n2",
                "sequenceId": 2,
                "nodeDescription": "middle",
                "nodePosition": {"x": 5.0, "y": 2.5, "mapId": "hall-1"},
                "released": True,
            },
            {"nodeId": "n3", "sequenceId": 4, "released": False},
        ],
        "edgeStates": [
            {
                "edgeId": "e1",
                "sequenceId": 1,
                "edgeDescription": "aisle",
                "released": True,
                "trajectory": {
                    "degree": 1,
                    "knotVector": [0, 0, 1, 1],
                    "controlPoints": [{"x": 1.0, "y": 2.5}, {"x": 5.0, "y": 2.5}],
                },
            },
            {"edgeId": "e2", "sequenceId": 3, "released": False},
        ],
        "agvPosition": {
            "positionInitialized": True,
            "localizationScore": 0.9,
            "deviationRange": 0.05,
            "x": 2.0,
            "y": 2.5,
            "theta": 0.0,
            "mapId": "hall-1",
            "mapDescription": "ground floor",
        },
        "velocity": {"vx": 1.0, "vy": 0.0, "omega": 0.0},
        "loads": [
            {
                "loadId": "pallet-77",
                "loadType": "EPAL",
                "loadPosition": "front",
                "boundingBoxReference": {"x": 0.0, "y": 0.0, "z": 0.1, "theta": 0.0},
                "loadDimensions": {"length": 1.2, "width": 0.8, "height": 1.0},
                "weight": 250.0,
            }
        ],
        "driving": True,
        "paused": False,
        "newBaseRequest": False,
        "distanceSinceLastNode": 1.0,
        "actionStates": [
            {
                "actionId": "a-pick-1",
                "actionType": "pick",
                "actionDescription": "pick pallet",
                "actionStatus": "FINISHED",
                "resultDescription": "pallet-77",
            },
            {"actionId": "a-w", "actionStatus": "RUNNING"},
        ],
        "batteryState": {
            "batteryCharge": 80.0,
            "batteryVoltage": 24.1,
            "batteryHealth": 95,
            "charging": False,
            "reach": 12000,
        },
        "operatingMode": "AUTOMATIC",
        "errors": [
            {
                "errorType": "orderUpdateError",
                "errorReferences": [
                    {"referenceKey": "orderId", "referenceValue": "order-1234"},
                    {"referenceKey": "orderUpdateId", "referenceValue": "0"},
                ],
                "errorDescription": "lower orderUpdateId",
                "errorLevel": "WARNING",
            }
        ],
        "information": [
            {
                "infoType": "route",
                "infoReferences": [{"referenceKey": "edgeId", "referenceValue": "e1"}],
                "infoDescription": "driving",
                "infoLevel": "INFO",
            }
        ],
        "safetyState": {"eStop": "NONE", "fieldViolation": False},
    }


def visualization_example() -> dict:
    s = state_example()
    return {**header(100), "agvPosition": s["agvPosition"], "velocity": s["velocity"]}


def connection_example() -> dict:
    return {**header(0), "connectionState": "CONNECTIONBROKEN"}


def factsheet_example() -> dict:
    return {
        **header(1),
        "typeSpecification": {
            "seriesName": "Carrier X",
            "seriesDescription": "small carrier",
            "agvKinematic": "DIFF",
            "agvClass": "CARRIER",
            "maxLoadMass": 500.0,
            "localizationTypes": ["NATURAL"],
            "navigationTypes": ["AUTONOMOUS"],
        },
        "physicalParameters": {
            "speedMin": 0.05,
            "speedMax": 2.0,
            "accelerationMax": 0.5,
            "decelerationMax": 1.0,
            "heightMin": 0.3,
            "heightMax": 0.4,
            "width": 0.8,
            "length": 1.2,
        },
        "protocolLimits": {
            "maxStringLens": {"msgLen": 65536, "idLen": 64, "idNumericalOnly": False},
            "maxArrayLens": {"order.nodes": 100, "order.edges": 99, "state.errors": 10},
            "timing": {
                "minOrderInterval": 1.0,
                "minStateInterval": 0.5,
                "defaultStateInterval": 30.0,
                "visualizationInterval": 0.1,
            },
        },
        "protocolFeatures": {
            "optionalParameters": [
                {"parameter": "order.nodes.nodePosition.allowedDeviationTheta", "support": "SUPPORTED"},
                {"parameter": "order.edges.trajectory", "support": "REQUIRED", "description": "NURBS"},
            ],
            "agvActions": [
                {"actionType": "startPause", "actionScopes": ["INSTANT"]},
                {
                    "actionType": "pick",
                    "actionDescription": "pick a load",
                    "actionScopes": ["NODE", "EDGE"],
                    "actionParameters": [
                        {"key": "stationType", "valueDataType": "STRING"},
                        {"key": "height", "valueDataType": "FLOAT", "description": "m",
                         "isOptional": True},
                    ],
                    "resultDescription": "loadId",
                },
            ],
        },
        "agvGeometry": {
            "wheelDefinitions": [
                {
                    "type": "DRIVE",
                    "isActiveDriven": True,
                    "isActiveSteered": False,
                    "position": {"x": 0.0, "y": 0.3, "theta": 0.0},
                    "diameter": 0.2,
                    "width": 0.05,
                    "centerDisplacement": 0.0,
                    "constraints": "none",
                }
            ],
            "envelopes2d": [
                {
                    "set": "mechanical",
                    "polygonPoints": [{"x": -0.6, "y": -0.4}, {"x": 0.6, "y": -0.4},
                                      {"x": 0.6, "y": 0.4}, {"x": -0.6, "y": 0.4}],
                    "description": "unloaded",
                }
            ],
            "envelopes3d": [{"set": "mechanical", "format": "DXF", "url": "ftp://x.invalid/a"}],
        },
        "loadSpecification": {
            "loadPositions": ["front"],
            "loadSets": [
                {
                    "setName": "DEFAULT",
                    "loadType": "EPAL",
                    "loadPositions": ["front"],
                    "boundingBoxReference": {"x": 0.0, "y": 0.0, "z": 0.0},
                    "loadDimensions": {"length": 1.2, "width": 0.8},
                    "maxWeight": 500.0,
                    "pickTime": 5.0,
                    "dropTime": 5.0,
                }
            ],
        },
        "localizationParameters": {},
    }


EXAMPLES = {
    "order": order_example,
    "instantActions": instant_actions_example,
    "state": state_example,
    "visualization": visualization_example,
    "connection": connection_example,
    "factsheet": factsheet_example,
}

# ---- fields per the spec's tables (paths into the examples above) ------------------------------

HEADER = ["headerId", "timestamp", "version", "manufacturer", "serialNumber"]
N0, E0, A0 = "nodes/0", "edges/0", "nodes/0/actions/0"
TRAJ = "edges/0/trajectory"

REQUIRED = {
    "order": HEADER + [
        "orderId", "orderUpdateId", "nodes", "edges",
        f"{N0}/nodeId", f"{N0}/sequenceId", f"{N0}/released", f"{N0}/actions",
        f"{N0}/nodePosition/x", f"{N0}/nodePosition/y", f"{N0}/nodePosition/mapId",
        f"{A0}/actionType", f"{A0}/actionId", f"{A0}/blockingType",
        f"{A0}/actionParameters/0/key", f"{A0}/actionParameters/0/value",
        f"{E0}/edgeId", f"{E0}/sequenceId", f"{E0}/released", f"{E0}/startNodeId",
        f"{E0}/endNodeId", f"{E0}/actions",
        f"{TRAJ}/degree", f"{TRAJ}/knotVector", f"{TRAJ}/controlPoints",
        f"{TRAJ}/controlPoints/0/x", f"{TRAJ}/controlPoints/0/y",
        "edges/0/actions/0/blockingType",
    ],
    "instantActions": HEADER + [
        "actions", "actions/0/actionType", "actions/0/actionId", "actions/0/blockingType",
        "actions/1/actionParameters/0/key", "actions/1/actionParameters/0/value",
    ],
    "state": HEADER + [
        "orderId", "orderUpdateId", "lastNodeId", "lastNodeSequenceId", "nodeStates",
        "edgeStates", "driving", "actionStates", "batteryState", "operatingMode", "errors",
        "safetyState",
        "nodeStates/0/nodeId", "nodeStates/0/sequenceId", "nodeStates/0/released",
        "nodeStates/0/nodePosition/mapId",
        "edgeStates/0/edgeId", "edgeStates/0/sequenceId", "edgeStates/0/released",
        "edgeStates/0/trajectory/knotVector",
        "agvPosition/positionInitialized", "agvPosition/x", "agvPosition/y",
        "agvPosition/theta", "agvPosition/mapId",
        "loads/0/boundingBoxReference/x", "loads/0/boundingBoxReference/y",
        "loads/0/boundingBoxReference/z",
        "loads/0/loadDimensions/length", "loads/0/loadDimensions/width",
        "actionStates/0/actionId", "actionStates/0/actionStatus",
        "batteryState/batteryCharge", "batteryState/charging",
        "errors/0/errorType", "errors/0/errorLevel",
        "errors/0/errorReferences/0/referenceKey", "errors/0/errorReferences/0/referenceValue",
        "information/0/infoType", "information/0/infoLevel",
        "information/0/infoReferences/0/referenceKey",
        "information/0/infoReferences/0/referenceValue",
        "safetyState/eStop", "safetyState/fieldViolation",
    ],
    "visualization": HEADER + [
        "agvPosition/positionInitialized", "agvPosition/x", "agvPosition/y",
        "agvPosition/theta", "agvPosition/mapId",
    ],
    "connection": HEADER + ["connectionState"],
    "factsheet": ["version", "manufacturer", "serialNumber",
                  "typeSpecification", "physicalParameters", "protocolLimits",
                  "protocolFeatures", "agvGeometry", "loadSpecification"]
    + [f"typeSpecification/{k}" for k in ("seriesName", "agvKinematic", "agvClass",
                                           "maxLoadMass", "localizationTypes", "navigationTypes")]
    + [f"physicalParameters/{k}" for k in ("speedMin", "speedMax", "accelerationMax",
                                            "decelerationMax", "heightMin", "heightMax",
                                            "width", "length")]
    + ["protocolLimits/maxStringLens", "protocolLimits/maxArrayLens", "protocolLimits/timing",
       "protocolLimits/timing/minOrderInterval", "protocolLimits/timing/minStateInterval",
       "protocolFeatures/optionalParameters", "protocolFeatures/agvActions",
       "protocolFeatures/optionalParameters/0/parameter",
       "protocolFeatures/optionalParameters/0/support",
       "protocolFeatures/agvActions/0/actionType", "protocolFeatures/agvActions/0/actionScopes",
       "protocolFeatures/agvActions/1/actionParameters/0/key",
       "protocolFeatures/agvActions/1/actionParameters/0/valueDataType"]
    + [f"agvGeometry/wheelDefinitions/0/{k}" for k in ("type", "isActiveDriven",
                                                        "isActiveSteered", "position",
                                                        "diameter", "width", "position/x",
                                                        "position/y")]
    + ["agvGeometry/envelopes2d/0/set", "agvGeometry/envelopes2d/0/polygonPoints",
       "agvGeometry/envelopes2d/0/polygonPoints/0/x", "agvGeometry/envelopes3d/0/set",
       "agvGeometry/envelopes3d/0/format",
       "loadSpecification/loadSets/0/setName", "loadSpecification/loadSets/0/loadType",
       "loadSpecification/loadSets/0/loadDimensions/length"],
}

OPTIONAL = {
    "order": ["zoneSetId", f"{N0}/nodeDescription", f"{N0}/nodePosition",
              f"{N0}/nodePosition/theta", f"{N0}/nodePosition/allowedDeviationXY",
              f"{N0}/nodePosition/allowedDeviationTheta", f"{N0}/nodePosition/mapDescription",
              f"{A0}/actionDescription", f"{A0}/actionParameters",
              f"{TRAJ}/controlPoints/0/weight"]
    + [f"{E0}/{k}" for k in ("edgeDescription", "maxSpeed", "maxHeight", "minHeight",
                              "orientation", "orientationType", "direction", "rotationAllowed",
                              "maxRotationSpeed", "trajectory", "length")],
    "instantActions": ["actions/1/actionDescription", "actions/1/actionParameters"],
    "state": ["zoneSetId", "agvPosition", "velocity", "loads", "paused", "newBaseRequest",
              "distanceSinceLastNode", "information",
              "nodeStates/0/nodeDescription", "nodeStates/0/nodePosition",
              "edgeStates/0/edgeDescription", "edgeStates/0/trajectory",
              "agvPosition/localizationScore", "agvPosition/deviationRange",
              "agvPosition/mapDescription", "velocity/vx", "velocity/vy", "velocity/omega",
              "loads/0/boundingBoxReference/theta", "loads/0/loadDimensions/height",
              "actionStates/0/actionType", "actionStates/0/actionDescription",
              "actionStates/0/resultDescription",
              "batteryState/batteryVoltage", "batteryState/batteryHealth", "batteryState/reach",
              "errors/0/errorReferences", "errors/0/errorDescription",
              "information/0/infoReferences", "information/0/infoDescription"]
    + [f"loads/0/{k}" for k in ("loadId", "loadType", "loadPosition", "boundingBoxReference",
                                "loadDimensions", "weight")],
    "visualization": ["agvPosition", "velocity", "agvPosition/localizationScore"],
    "connection": [],
    "factsheet": ["headerId", "timestamp", "localizationParameters",
                  "typeSpecification/seriesDescription",
                  "protocolLimits/maxStringLens/msgLen",
                  "protocolLimits/maxStringLens/idNumericalOnly",
                  "protocolLimits/maxArrayLens/order.nodes",
                  "protocolLimits/timing/defaultStateInterval",
                  "protocolLimits/timing/visualizationInterval",
                  "protocolFeatures/optionalParameters/1/description",
                  "protocolFeatures/agvActions/1/actionDescription",
                  "protocolFeatures/agvActions/1/actionParameters",
                  "protocolFeatures/agvActions/1/resultDescription",
                  "protocolFeatures/agvActions/1/actionParameters/1/description",
                  "protocolFeatures/agvActions/1/actionParameters/1/isOptional",
                  "agvGeometry/wheelDefinitions", "agvGeometry/envelopes2d",
                  "agvGeometry/envelopes3d", "agvGeometry/wheelDefinitions/0/position/theta",
                  "agvGeometry/wheelDefinitions/0/centerDisplacement",
                  "agvGeometry/wheelDefinitions/0/constraints",
                  "agvGeometry/envelopes2d/0/description", "agvGeometry/envelopes3d/0/url",
                  "loadSpecification/loadPositions", "loadSpecification/loadSets",
                  "loadSpecification/loadSets/0/loadPositions",
                  "loadSpecification/loadSets/0/maxWeight",
                  "loadSpecification/loadSets/0/boundingBoxReference"],
}

# (path, a value outside the enum)
ENUMS = {
    "order": [(f"{A0}/blockingType", "NOTE"), (f"{A0}/blockingType", "hard"),
              (f"{E0}/orientationType", "LOCAL")],
    "instantActions": [("actions/0/blockingType", "BLOCKING")],
    "state": [("operatingMode", "AUTO"), ("operatingMode", "automatic"),
              ("actionStates/0/actionStatus", "DONE"), ("errors/0/errorLevel", "ERROR"),
              ("information/0/infoLevel", "WARNING"), ("safetyState/eStop", "ACTIVE")],
    "visualization": [],
    "connection": [("connectionState", "DISCONNECTED"), ("connectionState", "online")],
    "factsheet": [("typeSpecification/agvKinematic", "ACKERMANN"),
                  ("typeSpecification/agvClass", "DRONE"),
                  ("protocolFeatures/optionalParameters/0/support", "OPTIONAL"),
                  ("protocolFeatures/agvActions/0/actionScopes/0", "GLOBAL"),
                  ("protocolFeatures/agvActions/1/actionParameters/0/valueDataType", "TEXT"),
                  ("agvGeometry/wheelDefinitions/0/type", "OMNI")],
}

# (path, a value of the wrong JSON type)
WRONG_TYPES = {
    "order": [("orderId", 1234), ("orderUpdateId", "0"), ("orderUpdateId", 0.5),
              ("nodes", {}), (f"{N0}/released", "true"), (f"{N0}/sequenceId", "0"),
              (f"{N0}/nodePosition/x", "1.0"), (f"{N0}/actions", None),
              (f"{E0}/maxSpeed", "fast"), (f"{E0}/rotationAllowed", 0),
              (f"{TRAJ}/knotVector", 1.0), ("version", 2.0), ("manufacturer", None)],
    "instantActions": [("actions", {"actionType": "startPause"}), ("actions/0/actionId", 1)],
    "state": [("driving", "false"), ("lastNodeSequenceId", -1), ("nodeStates", None),
              ("agvPosition/theta", "0"), ("batteryState/charging", 1),
              ("batteryState/batteryHealth", 95.5), ("errors", {}),
              ("safetyState/fieldViolation", "no"), ("loads", {})],
    "visualization": [("agvPosition/x", None), ("velocity/vx", "1")],
    "connection": [("connectionState", True), ("serialNumber", 1)],
    "factsheet": [("physicalParameters/speedMax", "2"), ("typeSpecification/navigationTypes",
                                                         "AUTONOMOUS"),
                  ("protocolLimits/maxStringLens/idLen", -1),
                  ("protocolLimits/maxStringLens/idNumericalOnly", "false"),
                  ("headerId", -1)],
}


# ---- helpers ---------------------------------------------------------------------------------


def _keys(path: str) -> list:
    return [int(k) if k.isdigit() else k for k in path.split("/")]


def _parent(message: dict, path: str):
    keys = _keys(path)
    node = message
    for k in keys[:-1]:
        node = node[k]
    return node, keys[-1]


def without(message: dict, path: str) -> dict:
    out = copy.deepcopy(message)
    parent, key = _parent(out, path)
    assert isinstance(parent, dict) and key in parent, f"example lacks {path}"
    del parent[key]
    return out


def with_value(message: dict, path: str, value) -> dict:
    out = copy.deepcopy(message)
    parent, key = _parent(out, path)
    if isinstance(parent, dict):
        assert key in parent, f"example lacks {path}"
    parent[key] = value
    return out


def invalid(kind: str, message: dict) -> bool:
    with pytest.raises(AssertionError):
        check_message(kind, message)
    return True


def rejected(kind: str, message: dict, expect: str = "") -> bool:
    """True if the message has a violation (whose text contains `expect`)."""
    return any(expect in line for line in errors(kind, message))


# ---- tests (loops inside the tests keep the run well under 2 s) --------------------------------

KINDS = list(EXAMPLES)


def test_all_kinds_have_schema_and_example():
    assert set(SCHEMAS) == set(EXAMPLES) == set(REQUIRED) == set(OPTIONAL)
    for schema in SCHEMAS.values():
        assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
        assert schema["type"] == "object"


@pytest.mark.parametrize("kind", KINDS)
def test_valid_example_passes(kind):
    check_message(kind, EXAMPLES[kind]())


@pytest.mark.parametrize("kind", KINDS)
def test_removing_required_field_fails(kind):
    example = EXAMPLES[kind]()
    accepted = [p for p in REQUIRED[kind]
                if not rejected(kind, without(example, p), "is a required property")]
    assert accepted == [], f"{kind}: still valid without these required fields"


@pytest.mark.parametrize("kind", KINDS)
def test_removing_optional_field_passes(kind):
    example = EXAMPLES[kind]()
    refused = {p: errors(kind, without(example, p)) for p in OPTIONAL[kind]}
    assert {p: e for p, e in refused.items() if e} == {}


@pytest.mark.parametrize("kind", KINDS)
def test_wrong_enum_value_fails(kind):
    example = EXAMPLES[kind]()
    accepted = [(p, v) for p, v in ENUMS[kind]
                if not rejected(kind, with_value(example, p, v), "is not one of")]
    assert accepted == []


@pytest.mark.parametrize("kind", KINDS)
def test_wrong_type_fails(kind):
    example = EXAMPLES[kind]()
    accepted = [(p, v) for p, v in WRONG_TYPES[kind]
                if not rejected(kind, with_value(example, p, v))]
    assert accepted == []


@pytest.mark.parametrize("kind", KINDS)
def test_bad_header_id_fails(kind):
    example = EXAMPLES[kind]()
    bad = [-1, 4294967296, 1.5, "1", None]
    accepted = [h for h in bad if not rejected(kind, with_value(example, "headerId", h))]
    assert accepted == []


@settings(max_examples=40, deadline=None)
@given(header_id=st.integers(min_value=0, max_value=4294967295))
def test_any_uint32_header_id_passes(header_id):
    check_message("connection", with_value(connection_example(), "headerId", header_id))


@settings(max_examples=40, deadline=None)
@given(header_id=st.integers(max_value=-1) | st.integers(min_value=4294967296))
def test_header_id_outside_uint32_fails(header_id):
    assert invalid("connection", with_value(connection_example(), "headerId", header_id))


def test_utc_timestamps_pass():
    good = [
        "2026-12-21T10:00:00.000Z",
        "2017-04-15T11:40:03.12Z",  # the spec's example (6.4)
        "2026-12-21T10:00:00Z",
        "2026-12-21T23:59:59.999999Z",
        "2024-02-29T00:00:00.0Z",
    ]
    for kind, example in EXAMPLES.items():
        for timestamp in good:
            check_message(kind, with_value(example(), "timestamp", timestamp))


def test_bad_timestamps_fail():
    bad = [
        "2026-12-21T10:00:00.000",        # no time zone
        "2026-12-21T10:00:00.000+01:00",  # not UTC
        "2026-12-21T10:00:00.000+00:00",  # UTC, but not written with Z
        "2026-12-21T10:00:00.000z",
        "2026-12-21 10:00:00.000Z",       # no T
        "2026-12-21",
        "10:00:00Z",
        "2026-13-21T10:00:00.000Z",       # month 13
        "2026-02-30T10:00:00.000Z",       # no such day
        "2025-02-29T10:00:00.000Z",       # not a leap year
        "2026-12-21T24:00:00.000Z",
        "2026-12-21T10:00:00.Z",
        "1766311200",
        "",
        1766311200,
        None,
    ]
    accepted = [(kind, ts) for kind, example in EXAMPLES.items() for ts in bad
                if not rejected(kind, with_value(example(), "timestamp", ts))]
    assert accepted == []


def test_version_is_semver_string():
    for version in (2, 2.0, "2.0", "v2.0.0", "2.0.0.1", ""):
        assert invalid("state", with_value(state_example(), "version", version))


def test_serial_number_is_a_topic_level():
    for serial in ("agv/1", "agv 1", "", 1):
        assert invalid("state", with_value(state_example(), "serialNumber", serial))


def test_order_needs_at_least_one_node():
    assert invalid("order", {**order_example(), "nodes": [], "edges": []})


def test_single_node_order_with_empty_edges_passes():
    message = order_example()
    message["nodes"], message["edges"] = message["nodes"][:1], []
    check_message("order", message)


def test_order_ranges():
    bad = [
        (f"{N0}/nodePosition/theta", 3.5),
        (f"{N0}/nodePosition/allowedDeviationTheta", -0.1),
        (f"{N0}/nodePosition/allowedDeviationXY", -1.0),
        (f"{TRAJ}/degree", 0.5),
        (f"{TRAJ}/knotVector/2", 1.5),
        (f"{TRAJ}/controlPoints/0/weight", 0.0),
        ("orderUpdateId", -1),
        ("orderUpdateId", 4294967296),
        (f"{N0}/sequenceId", -2),
    ]
    example = order_example()
    assert [(p, v) for p, v in bad if not rejected("order", with_value(example, p, v))] == []


def test_state_ranges():
    bad = [
        ("agvPosition/localizationScore", 1.1),
        ("agvPosition/theta", -4.0),
        ("batteryState/batteryHealth", 101),
        ("batteryState/reach", -5),
        ("loads/0/weight", -1.0),
    ]
    example = state_example()
    assert [(p, v) for p, v in bad if not rejected("state", with_value(example, p, v))] == []


def test_extension_fields_are_allowed_at_top_level():
    check_message("state", {**state_example(), "vendorExtension": {"anything": [1, 2]}})


def test_minimal_factsheet_passes():
    full = factsheet_example()
    minimal = {k: full[k] for k in ("version", "manufacturer", "serialNumber",
                                    "typeSpecification", "physicalParameters")}
    minimal["protocolLimits"] = {"maxStringLens": {}, "maxArrayLens": {},
                                 "timing": {"minOrderInterval": 1.0, "minStateInterval": 1.0}}
    minimal["protocolFeatures"] = {"optionalParameters": [], "agvActions": []}
    minimal["agvGeometry"] = {}
    minimal["loadSpecification"] = {}
    check_message("factsheet", minimal)


def test_idle_state_passes():
    """State right after boot: no order, empty strings and zeros as the spec prescribes."""
    full = state_example()
    idle = {k: full[k] for k in HEADER + ["batteryState", "safetyState"]}
    idle.update(orderId="", orderUpdateId=0, lastNodeId="", lastNodeSequenceId=0, nodeStates=[],
                edgeStates=[], driving=False, actionStates=[], operatingMode="AUTOMATIC",
                errors=[])
    check_message("state", idle)


def test_error_message_names_path_and_all_violations():
    message = without(order_example(), f"{E0}/startNodeId")
    message["nodes"][1]["released"] = "yes"
    with pytest.raises(AssertionError) as info:
        check_message("order", message)
    text = str(info.value)
    assert "invalid VDA 5050 order message (2 violation(s))" in text
    assert "at /edges/0: 'startNodeId' is a required property" in text
    assert "at /nodes/1/released" in text


def test_unknown_kind_is_an_error():
    with pytest.raises(KeyError):
        errors("orders", {})
