"""Loop analysis beyond one operating point: zeros, margins and sweeps of the linear models."""
