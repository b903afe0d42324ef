"""Exception classes; every error the package raises on bad input derives from these."""


class FrontierTreeError(Exception):
    """Base class of all errors raised by frontier_tree_explorer."""


class ConfigError(FrontierTreeError, ValueError):
    """A configuration value is missing, mistyped or out of range; the message names it."""


class ScanError(FrontierTreeError, ValueError):
    """A laser scan cannot be turned into points (bad fields, lengths, or no valid reading)."""


class MapFileError(FrontierTreeError):
    """A map_server map (YAML + image) cannot be read or is inconsistent."""


class PlanningError(FrontierTreeError):
    """A path query was malformed (start or goal outside the grid)."""


class ScanMatchError(FrontierTreeError):
    """Two point clouds cannot be matched (too few points)."""


class TreeError(FrontierTreeError, KeyError):
    """A frontier tree query named a node, map or edge that does not exist."""


class BagError(FrontierTreeError):
    """A rosbag or log is corrupt, truncated, or lacks the topics needed."""
