"""The robot process's node, by role: base.RobotNode (clock, ending, publishing, counters), leader.LeaderNode
(robot 0 drives the route), follower.FollowerNode (robot i follows robot i - 1 through its camera). A node
reads its robot through a driver (agents/drivers) and talks to the run on the run's bus."""
