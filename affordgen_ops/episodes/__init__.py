"""Point-cloud training episodes: the paper's "point cloud digital cousin" stage, and DP3's zarr datasets.

One module per concept:

- ``pinhole``: the task camera's pose, intrinsics and rays (``sim.camera.CameraSpec``);
- ``robot``: the task environment's Panda (ManiSkill's URDF and visual meshes), posed by Pinocchio;
- ``raycast``: the CPU depth renderer (open3d ``RaycastingScene``), visible surfaces only;
- ``cousin``: the robot and the new mesh at recorded states through the camera;
- ``goal_replay``: the goal's points from the source demonstration's cloud (appendix: occlusion replay);
- ``assemble``: crop and 1024-point farthest point sampling; ``observation_from_camera`` for evaluation;
- ``trajectory``: the trajectories parquet read episode by episode;
- ``record`` / ``folder``: an episode as an MCAP in the source demonstrations' schema, the folder's record;
- ``render``: the stage (``render_episodes``); ``dataset``: episodes to a DP3 zarr store;
- ``reference``: SAPIEN's camera on recorded states (the renderer's reference; clouds for a bare source);
- ``source_trajectory``: a recorded demonstration written as a trajectories file (the training/evaluation gap).

Nothing here imports Dagster; docs/episodes.md describes the choices and the measurements.
"""
