"""devsim: the URG-04LX and PTU-46 emulated on pseudo-terminals, on one simulated clock, with the
scene's physics; also the direct mode (POINTS without devices) and the ground-truth writer.
See README.md."""
