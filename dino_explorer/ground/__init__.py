"""Ground-station side of the project: the MAVProxy module (``module load dino_explorer.ground.mavproxy_dino``)."""
