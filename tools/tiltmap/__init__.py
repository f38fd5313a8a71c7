"""tiltmap: 3D MLS maps from a 2D laser on a pan-tilt unit (shared Python code)."""
