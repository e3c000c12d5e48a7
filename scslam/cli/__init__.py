"""The ``scslam`` command line: the only package that parses arguments, prints or exits.

Each subcommand turns its arguments into calls of library functions and prints what they return.
Before it runs, the packages it needs (and only those: ``config show`` needs none of torch, gtsam
and open3d) are imported and their versions checked, so a missing or broken install is one line
that says what to install. Errors of the user's input (:class:`scslam.errors.ScslamError`) become
one line on stderr and exit code 2; anything else is a bug and keeps its traceback.
"""

from scslam.cli.app import OMP_WAIT_POLICY, RUN_EXAMPLES, SLAM_NEEDS, build_parser, main
from scslam.cli.commands import format_weights_info, parse_size

__all__ = ["OMP_WAIT_POLICY", "RUN_EXAMPLES", "SLAM_NEEDS", "build_parser", "format_weights_info", "main", "parse_size"]
