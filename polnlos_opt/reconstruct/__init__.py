"""From photographs (a calibrated polariser capture) to a reconstruction."""
