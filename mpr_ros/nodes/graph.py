"""The graph's shape, which the launcher and the nodes both need: which nodes it has, what each publishes,
the line the recorder logs when it is ready, the managed nodes and the line of their failed configure,
and --env's value for a PettingZoo env.

Imports nothing, so a node takes these names without importing the launcher (which imports the nodes).
"""

NODES = ("encoder_node", "agent_node", "trainer_node", "recorder", "simulator_bridge")
"""The nodes the launcher can start, in the order it starts them (the bridge last: it begins the episodes)."""
COMPOSED = "encoder_agent"
"""With ``--compose``: encoder_node and agent_node in this one process (mpr_ros.nodes.encoder_agent)."""
PUBLISHES = {"encoder_node": ("representation", "nearest_opponent"), "agent_node": ("action",),
             "trainer_node": ("checkpoint", "checkpoint_data")}
"""Topics of the nodes started before the bridge, which the recorder must have matched before it starts."""
RECORDER_READY = "recorder ready: publishers matched on"
"""The line the recorder logs once it has matched those publishers (the bridge starts after it)."""
CONFIGURE_FAILED = "configure failed:"
"""What a managed node (encoder_node, agent_node) logs, with the reason, when its configure transition fails:
the launcher names that reason when it stops the graph."""
MANAGED = {"encoder_node": ("encoder_node",), "agent_node": ("agent_node",),
           COMPOSED: ("encoder_node", "agent_node")}
"""The managed (lifecycle) nodes of each process the launcher starts: it drives their transitions."""
PETTINGZOO = "pettingzoo"
"""The env (--env, the env parameter) of a PettingZoo ParallelEnv named by the factory parameters."""
