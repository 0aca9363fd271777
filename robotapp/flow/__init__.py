"""Optical flow for the guide robot: the fixed-point core of seed 000 (section 2).

FlowCore runs the C kernel (robotapp.flow._flowcore) when it is built, else the
bit-identical NumPy reference (robotapp.flow.reference).
"""
from .core import FlowCore, FlowParams, FlowResult

__all__ = ["FlowCore", "FlowParams", "FlowResult"]
