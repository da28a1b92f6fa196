"""The simulation layer: pymunk world, ray casts, sensors, observation builder, rendering and the env."""
