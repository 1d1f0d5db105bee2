"""The cell stand-in: synthetic tabletop scenes, scene bags, bag replay and the arm-and-camera
stand-in node."""
