"""The camera pipeline: ChArUco calibration, polariser captures, synthetic photographs (OpenCV)."""
