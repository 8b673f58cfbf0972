"""From a 3D trace to robot motion: depth rescaling, end-effector path, timing, inverse kinematics.

Pipeline (:func:`tracegen.control.plan.plan_from_trace`): rescale the trace's depth to the sensor
(:mod:`depth_rescale`) -> select the end-effector's points and aggregate them into a TCP path in the
robot base frame (:mod:`ee_path`) -> time it under velocity/acceleration limits (:mod:`timing`) -> mink
IK on the robot alone (:mod:`tracegen.robots.ik`) -> a joint trajectory with explicit gripper events
(:mod:`trajectory`). Execution needs :mod:`tracegen.robots`, never the simulator. :mod:`policy` closes
the loop in simulation; :mod:`predict` runs a checkpoint.
Heavy imports (mujoco, mink, torch) happen inside the functions that need them.
"""
