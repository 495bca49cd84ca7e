"""The MOBIL+IDM baseline of Sec. 4.2: IDM car following, MOBIL lane decisions and a
quintic lane-change trajectory, driving the environment through the agent's action interface;
and a scripted patient pass (ours, not the paper's), a demonstrator for the training.
"""

from hybridlane.baselines.controller import MobilIdmController
from hybridlane.baselines.idm import IDMParams, desired_gap, equilibrium_gap, idm_acceleration
from hybridlane.baselines.mobil import (
    lane_change_accelerations,
    mobil_decision,
    mobil_incentive,
    nearest_in_lane,
)
from hybridlane.baselines.scripted_pass import ScriptedPassController, unsupported_scenario
from hybridlane.baselines.trajectory import QuinticLaneChange, quintic_duration, quintic_profile

__all__ = [
    "IDMParams", "MobilIdmController", "QuinticLaneChange", "ScriptedPassController", "desired_gap", "equilibrium_gap",
    "idm_acceleration", "lane_change_accelerations", "mobil_decision", "mobil_incentive",
    "nearest_in_lane", "quintic_duration", "quintic_profile", "unsupported_scenario",
]
