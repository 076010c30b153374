# Issue 32's 200-run campaign: 3 missions x 4 swarm sizes x 3 winds x (a clean row + 5 fault kinds) = 216 runs,
# each fault at a time drawn per row. Expectations are ArduCopter's answers (docs/missions.md, "Faults"):
#   swarm campaign bench/campaign_200.yaml --out /tmp/campaign_200
name: faults-200
missions: [../missions/formation.yaml, ../missions/swarm_goto_grid.yaml, ../missions/swarm_goto_follow.yaml]
vehicles: [2, 3, 5, 8]
seeds: [0]
wind: [0, 2, 4]
wind_dir: 90
faults:
  - none
  - {name: motor, param: SIM_ENGINE_FAIL, value: 1, sysid: 1, at: [3, 9], expect: CRASH}      # a quad on 3 motors
  - {name: gps, param: SIM_GPS_DISABLE, value: 1, sysid: 2, at: [3, 9],
     expect: {mode: LAND, within_s: 10}}                                                  # FS_EKF_ACTION 1
  - {name: batt_low, param: SIM_BATT_VOLTAGE, value: 3.4, sysid: 1, at: [3, 9],
     expect: {mode: RTL, within_s: 10}}                                                   # BATT_FS_LOW_ACT 2
  - {name: batt_crit, param: SIM_BATT_VOLTAGE, value: 3.2, sysid: 2, at: [3, 9],
     expect: {mode: LAND, within_s: 10}}                                                  # BATT_FS_CRT_ACT 1
  - {name: link, param: SIM_LINK_DROP, value: 100, sysid: 1, at: [3, 9], expect: FAILED}  # heard no more (FS_GCS_ENABLE 1: RTL)
expect: SUCCESS
speedup: 5
timeout_s: 150
retries: 2
params: {FS_GCS_ENABLE: 1}
