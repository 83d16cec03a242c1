"""Tests of attnplan.execution.vda5050: master control, AGVs, the broker, interoperation."""
