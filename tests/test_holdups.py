"""Tests of the holdup data types (crbridge.holdups)."""

from __future__ import annotations

import pydantic
import pytest

from crbridge.errors import ValidationError
from crbridge.holdups import ColumnHoldup, ExchangerHoldup, VesselHoldup, holdup_from_dict


def test_column_holdup_validates_lists() -> None:
    with pytest.raises(pydantic.ValidationError, match="finite positive"):
        ColumnHoldup(tray_holdup_m3=[0.1, -0.1])
    with pytest.raises(pydantic.ValidationError, match="tray counts disagree"):
        ColumnHoldup(tray_holdup_m3=[0.1, 0.1], tray_liquid_flow_m3_per_min=[0.05])
    with pytest.raises(pydantic.ValidationError, match="feed_tray"):
        ColumnHoldup(tray_holdup_m3=[0.1, 0.1], feed_tray=3)
    ok = ColumnHoldup(tray_holdup_m3=[0.1, 0.1], n_trays=2, feed_tray=1)
    assert ok.kind == "column"


def test_holdups_are_frozen_and_strict() -> None:
    v = VesselHoldup(volume_m3=1.0, flow_m3_per_min=0.1)
    with pytest.raises(pydantic.ValidationError):
        v.volume_m3 = 2.0  # type: ignore[misc]
    with pytest.raises(pydantic.ValidationError):
        VesselHoldup(volume_m3=1.0, flow_m3_per_min=0.1, colour="red")  # type: ignore[call-arg]


def test_holdup_from_dict_round_trip() -> None:
    ex = ExchangerHoldup(area_m2=10.0, n_tubes=20, tube_length_m=3.0)
    assert holdup_from_dict(ex.model_dump()) == ex
    col = ColumnHoldup(tray_holdup_m3=[0.1], tray_liquid_flow_m3_per_min=[0.05])
    assert holdup_from_dict(col.model_dump()) == col


def test_holdup_from_dict_errors() -> None:
    with pytest.raises(ValidationError, match="kind"):
        holdup_from_dict({"kind": "reactor"})
    with pytest.raises(ValidationError, match="volume_m3") as info:
        holdup_from_dict({"kind": "vessel", "volume_m3": -1.0, "flow_m3_per_min": 1.0})
    assert info.value.key == "vessel"
