"""AIRGAIT control studio: model, controllers and simulator of the AIRGAIT hip-knee orthosis.

Pure package: no web, sockets or 3D view (tests/test_purity.py keeps it so). Frames and units:
docs/conventions.md.
"""

__version__ = "0.1.0"
