"""Gaits as data, contact schedules and the Raibert pattern generator (DESIGN §2)."""

from vnqp.gait.config import GaitConfig
from vnqp.gait.gaits import (
    GAITS,
    Gait,
    bound,
    contact_schedule,
    get_gait,
    pace,
    pronk,
    trot,
)
from vnqp.gait.pattern import FootPlan, plan_footholds

__all__ = [
    "GAITS",
    "FootPlan",
    "Gait",
    "GaitConfig",
    "bound",
    "contact_schedule",
    "get_gait",
    "pace",
    "plan_footholds",
    "pronk",
    "trot",
]
