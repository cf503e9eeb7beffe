"""Loop analysis of the sampled attitude loop: margins, zeros, actuator-level loops."""
