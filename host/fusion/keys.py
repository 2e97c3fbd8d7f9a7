"""Config keys of the vision fusion ([depth_camera], [nir_camera], [fusion])."""
from host.config import Key

KEYS: list[Key] = []
