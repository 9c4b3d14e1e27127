"""The README's demo: for now it shows what exists (the arm model); the full ROS 2 scenario
(sim_node + perception_node + controller_node) lands with issue "The whole system running".
"""
import sys

from mvee_avoidance.tools import arm_info


def main(args=None) -> int:
    print('mvee_avoidance demo: the full scenario is not built yet; showing the arm model.')
    return arm_info.main([] if args is None else args)


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
