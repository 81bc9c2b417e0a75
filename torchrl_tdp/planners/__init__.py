"""TensorDict planners: TDP, TDP_Inv and the baselines, all from the same trained models."""
from torchrl_tdp.planners.base import DiffusionPlannerBase
from torchrl_tdp.planners.decision_diffuser import DecisionDiffuserPlanner
from torchrl_tdp.planners.diffuser import DiffuserPlanner
from torchrl_tdp.planners.tdp import REPLAN_CRITERIA, TemporalDiffusionPlanner
from torchrl_tdp.planners.tree import TrajectoryTree, TreeWarmStartPlanner

__all__ = ["DecisionDiffuserPlanner", "DiffuserPlanner", "DiffusionPlannerBase", "REPLAN_CRITERIA",
           "TemporalDiffusionPlanner", "TrajectoryTree", "TreeWarmStartPlanner"]
