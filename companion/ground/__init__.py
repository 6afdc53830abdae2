"""Ground-station side of the project: the MAVProxy module (``module load companion.ground.mavproxy_dino``)."""
