"""The one type-name lookup (twipr_msgs_py.msg_types)."""

from __future__ import annotations

import pytest

from twipr_msgs_py.msg_types import MessageTypeError, message_class
from twipr_msgs_py.topics import TOPICS


def test_every_topic_type_resolves_to_its_class():
    for spec in TOPICS:
        cls = message_class(spec.type)
        assert cls.__name__ == spec.type.rsplit("/", 1)[1] and spec.msg_class is cls
    assert message_class("sensor_msgs/JointState") is message_class("sensor_msgs/msg/JointState")


@pytest.mark.parametrize("bad", ["JointState", "nope_msgs/msg/Thing", "sensor_msgs/msg/Nope",
                                 "a/b/c/d", ""])
def test_bad_type_names_raise_one_clear_error(bad):
    with pytest.raises(MessageTypeError):
        message_class(bad)
