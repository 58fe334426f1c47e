"""From a rig's raw captures to a measurement (SPEC §3): ENVI cubes, the acquisition
manifest and the calibration."""
