"""Public entry point of the generic quaternion UKF: ``from qukf.ukf import UKF``."""

from qukf.filters.records import InplaceModel
from qukf.filters.ukf import UKF
from qukf.filters.ukf_core import SigmaWeights, sigma_points, ukf_predict, ukf_update, ukf_update_gated, ukf_weights

__all__ = ["UKF", "InplaceModel", "SigmaWeights", "sigma_points", "ukf_predict", "ukf_update", "ukf_update_gated",
           "ukf_weights"]
