"""The robot's own loop across a process boundary: a robot side and an agent side that talk
over a small wire protocol, on one machine or two.

- :mod:`felis.robot.protocol`: the messages, their bytes and their checks;
- :mod:`felis.robot.transport`: ZeroMQ sockets, where they may listen, CURVE keys;
- :mod:`felis.robot.server`: the robot side (a :class:`~felis.robot.server.Driver` for the
  hardware, its tick loop and watchdog; ``felis serve`` serves a Gymnasium task with it);
- :mod:`felis.robot.link`: the agent side, :class:`~felis.robot.link.RemoteRobot`, a
  :class:`felis.Robot` that the runner drives in the real-time clock.

The link needs pyzmq: ``pip install 'felis[robot]'``.
"""
