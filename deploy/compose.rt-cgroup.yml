# Real-time scheduling from the container cgroups' real-time CPU time, for a daemon that cannot grant
# the rtprio ulimit of deploy/compose.rt.yml (runc: "error setting rlimit type 14") but has a real-time
# budget to share: cgroup v1 with real-time group scheduling (/sys/fs/cgroup/cpu/cpu.rt_runtime_us
# exists) and dockerd started with --cpu-rt-runtime=950000 (or "cpu-rt-runtime": 950000 in
# /etc/docker/daemon.json). Add it to either variant:
#   docker compose -f docker-compose.yml -f deploy/compose.host.yml -f deploy/compose.rt-cgroup.yml up
# Each container may run real-time for cpu_rt_runtime us of every 10 ms, on each CPU. The short period
# keeps a throttled container's pause within 10 ms, below the 20 ms staleness limits; the four budgets
# add up to the daemon's 95 %. The estimator stays unprioritised: it is off the hot path and has its
# own fallback. Without SCHED_FIFO the containers hold and latch on a 2-vCPU machine
# (docs/deployment.md, "Real-time settings").
# SCHED_FIFO without the rtprio ulimit needs root with SYS_NICE in the container: the services run as
# root there, with the image's other defaults (the credentials volume stays read-only to them).
x-rt: &rt
  user: root
  cap_add: [SYS_NICE]
  cpu_rt_period: 10000

services:
  router:  # every sample passes through it in secure mode
    <<: *rt
    cpu_rt_runtime: 2000
  robot:
    <<: *rt
    cpu_rt_runtime: 2500
  controller:
    <<: *rt
    cpu_rt_runtime: 2500
  supervisor:
    <<: *rt
    cpu_rt_runtime: 2500
