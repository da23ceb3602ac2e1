"""Simulated vehicle, tyres, hydraulic unit and sensors that answer on the gateway's bus."""
# python-can without asammdf's 0.45 s import (see rcp_gateway/__init__.py): the plant's node and
# CLI import python-can too, and may be the first to
import rcp_gateway  # noqa: F401

__version__ = "0.1.0"
