"""The planning core: model, gaits, transcription, solver, verification gate, library. Imports no ROS."""
