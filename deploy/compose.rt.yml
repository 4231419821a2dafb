# Real-time limits, only where the daemon can grant them: add -f deploy/compose.rt.yml to either
# variant. Where it cannot (runc: "error setting rlimit type 8: operation not permitted"), leave
# this file out: the services start and log that they run unprioritised (docs/deployment.md,
# "Real-time settings"). `make compose` tries it first.
x-rt: &rt
  cap_add:
    - SYS_NICE
  ulimits:
    rtprio: 99
    memlock: -1

services:
  router: *rt
  robot: *rt
  controller: *rt
  supervisor: *rt
  estimator: *rt
