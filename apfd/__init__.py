"""apfd: collision avoidance for multirotor drones with artificial potential fields."""

__version__ = "0.1.0"
