"""The core every service shares, free of Zenoh and MuJoCo.

One place for each concept the services must agree on:

* ``frames``   the RGB-D frame (intrinsics, ``T_base_cam``, frame id, stamp) and its wire conversion;
* ``support``  the support-plane fit (the tabletop assumption of secs. 5.1 and 6.3);
* ``gripper``  the Robotiq 2F-85 geometry (Figs. 3.3, 6.1);
* ``collision`` points inside the gripper's boxes at a pose (swept along the approach, batched) and
  the boxes' lowest point over a plane: the collision test of detect, refine and the sim;
* ``arm``      the arm description: workspace, reach, speed limits, grasp-execution heights and speeds;
* ``execution`` the one grasp execution (pre-grasp, approach, close, lift, hold) over an arm-driver protocol.
"""
