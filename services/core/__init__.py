"""The core every service shares, free of Zenoh and MuJoCo.

One place for each concept the services must agree on:

* ``frames``   the RGB-D frame (intrinsics, ``T_base_cam``, frame id, stamp) and its wire conversion;
* ``support``  the support-plane fit (the tabletop assumption of secs. 5.1 and 6.3);
* ``gripper``  the Robotiq 2F-85 geometry (Figs. 3.3, 6.1);
* ``arm``      the arm description: workspace, reach, speed limits, grasp-execution heights and speeds;
* ``execution`` the one grasp execution (pre-grasp, approach, close, lift, hold) over an arm-driver protocol.
"""
