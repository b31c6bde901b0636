"""The DDS options ``quadpayload sim`` and ``quadpayload fly`` share."""

from __future__ import annotations

import argparse


def add_dds_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--dds-domain",
        type=int,
        default=0,
        metavar="N",
        help="DDS domain id (PX4's UXRCE_DDS_DOM_ID, ROS_DOMAIN_ID; default 0)",
    )
    parser.add_argument(
        "--px4-release",
        choices=("1.15", "1.16"),
        default="1.15",
        help="PX4 release whose px4_msgs layouts and topic names to use (1.16 adds _v1 to "
        "vehicle_status); default 1.15",
    )
    parser.add_argument(
        "--dds-namespace",
        default="",
        metavar="NS",
        help="PX4's UXRCE_DDS_NS topic namespace (rt/NS/fmu/...; default none)",
    )
