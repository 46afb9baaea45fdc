"""Paths in the checkout the tests read: the repository root, the shipped policies and the base profile."""

from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
POLICIES = REPO / "policies"
BLIND_POLICY = POLICIES / "blind_reference.onnx"
PIE_POLICY = POLICIES / "pie_reference.onnx"
PROFILE_YAML = REPO / "calibration" / "lite3.yaml"
