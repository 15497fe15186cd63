# adapter_node config: Push played by two robots (tools/push_robot.py) -> the topic contract of env push.
#   adapter_node --ros-args -r __ns:=/mpr -p config:=config/push_robot.yaml          # live
#   adapter_node convert --config config/push_robot.yaml TYPED_BAG CONTRACT_BAG      # a recorded bag
# docs/adapter.md describes every key.
env: push                       # the contract must match env push's description (labels, action spaces)
rate_hz: 10                     # Push's dt = 0.1 s: one sample per env step
topics:                         # every typed topic read, with its type
  /robot/odom: nav_msgs/msg/Odometry        # the attacker (the ego): position and velocity
  /other/odom: nav_msgs/msg/Odometry        # the defender (the opponent)
  /robot/cmd_vel: geometry_msgs/msg/Twist   # the attacker's command: linear.x, linear.y = force direction
  /other/cmd_vel: geometry_msgs/msg/Twist
  /robot/reward: std_msgs/msg/Float64
  /robot/episode: std_msgs/msg/Bool         # true: an episode begins; false: it ends
  /robot/opponent: std_msgs/msg/String      # the opponent's label for the next episode (training data)
observation:                    # Push's ego observation; the target sits at the odom frame's origin
  - {label: target_dx, value: "-/robot/odom:pose.pose.position.x"}
  - {label: target_dy, value: "-/robot/odom:pose.pose.position.y"}
  - {label: defender_dx, value: "/other/odom:pose.pose.position.x - /robot/odom:pose.pose.position.x"}
  - {label: defender_dy, value: "/other/odom:pose.pose.position.y - /robot/odom:pose.pose.position.y"}
  - {label: vel_x, value: "/robot/odom:twist.twist.linear.x"}
  - {label: vel_y, value: "/robot/odom:twist.twist.linear.y"}
ego_action:                     # Push's 5 discrete actions: the row of values the command equals
  source: /robot/cmd_vel:linear.x,linear.y
  values: [[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]]    # none, -x, +x, -y, +y
opponent_action:
  source: /other/cmd_vel:linear.x,linear.y
  values: [[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]]
reward: /robot/reward:data
episodes:
  topic: /robot/episode
  label_topic: /robot/opponent
  episode_length: 25            # an episode ends (complete) at 25 steps, as Push truncates
