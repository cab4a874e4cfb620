# The main job (breathing_iiwa.yaml) on the Franka FR3 (models/fr3/fr3.sdf, written
# from Franka's published DH table, joint limits and inertias): the tip holds still
# while the breathing moves the trocar 2 cm peak to peak across the shaft at 0.25 Hz.
# The FR3's default port (models/robots.yaml) is the iiwa's, (0.55, 0, 0.30) m, so the
# two runs differ only in the arm.
base: breathing_iiwa.yaml
robot: fr3
