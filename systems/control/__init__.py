"""Control: the ruckig-smoothed local planner and the safety filter."""
