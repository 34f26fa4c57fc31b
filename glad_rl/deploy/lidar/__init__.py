"""The deployment's perception simulated end to end: a Mid-360 on the G1, LiDAR odometry, an elevation map."""
