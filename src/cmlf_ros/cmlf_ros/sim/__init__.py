"""Synthetic visuo-tactile interaction simulator (ROS-free: numpy / scipy / opencv).

  protocol.py    16 InteractionConfig (4 grip forces x 4 speeds) and the phase timeline
  contact.py     foam-cover normal law with relaxation, pad/pillar load sharing, pillar slip
  render.py      analytic ray casting (object primitive, gripper boxes, table, wall), Lambertian shading
  scene.py       placement of object, grasp and camera per trial
  trajectory.py  600 Hz time grid, prescribed tool motion, world poses of tool and object
  dynamics.py    trial physics and the 600 Hz contact dynamics loop (finger control, stick-slip)
  sensors.py     tactile streams, camera frames, exploration clouds
  episode.py     simulate_episode(): runs the parts above, all streams in memory
  bag_writer.py  write_episode_bag(): rosbag2 directory, MCAP + zstd, metadata v9, offered QoS

The object catalogue (core.catalog) and the Episode it fills (core.episode) live in core, which
the bag reader (bagio) shares without importing the simulator.

Frames (see scene.py and sensors.py for the full statement): world z up with the table at z = 0;
tool0 z = approach (down), y = closing/grasp axis (the ROTATE axis); tactile_left/right
z = pad normal into the object, y = -tool z (up), forces are forces on the pillars;
camera_color_optical_frame REP 103 optical. Poses are [x y z qx qy qz qw], qw >= 0.

Modelling choices worth knowing downstream:
  * contact friction between the pillars and the skin is 0.7 + 1.2 * mu (mu = catalog value),
    kinetic/static 0.8; with mu alone no 0.3-0.7 kg object could be held at 2.5-3.5 N;
  * after gross slip during LIFT/ROTATE the gripper re-grips (raises its force target, up to
    3x the configuration's grip force), as an incipient-slip controller would;
  * tactile values are quantised to 1 mN / 1 um / 1e-5 N m (sensor resolution);
  * Episode.info carries simulator internals (true normal force, closing distance, gross
    slip flag, phase bounds, ...) at 600 Hz for tests and analysis; it is not written to bags.
"""
