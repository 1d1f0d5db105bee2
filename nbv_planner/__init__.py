"""View planning: candidate views, ray casting, volumetric information, strategies; and the
planner and executive nodes that wrap them."""
