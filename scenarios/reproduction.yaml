# The paper's reproduction, and what goes beyond it: `electroloc reproduce
# --out results` runs these commands in order, each into its own subfolder
# of results/ (docs/reproduce.md). Paths are relative to this file. Every
# entry is the command one would type by hand, e.g. the second is
#   electroloc observe scenarios/slalom.yaml scenarios/perpendicular.yaml \
#     scenarios/diagonal.yaml --out results/observe
name: paper
description: "Baffet et al.'s Table II and Figs. 8-12, the observers on exact physics, eqs. (6)-(7) judged, the bench"
entries:
  - command: simulate            # Fig. 8: the paths, the currents and the logs
    scenarios: [slalom.yaml, perpendicular.yaml, diagonal.yaml]
    out: simulate
  - command: observe             # Table II, Figs. 9-11
    scenarios: [slalom.yaml, perpendicular.yaml, diagonal.yaml]
    out: observe
  - command: observability       # Sec. IV-A, Fig. 12
    scenarios: [slalom.yaml, perpendicular.yaml, diagonal.yaml]
    out: observability
  - command: observe             # 200 noise realisations per observer and initial estimate
    scenarios: [slalom.yaml, perpendicular.yaml, diagonal.yaml]
    options: {runs: 200}
    out: montecarlo
  - command: observe             # the same observers fed exact physics
    scenarios: [extra/slalom-exact.yaml, extra/perpendicular-exact.yaml, extra/diagonal-exact.yaml,
                extra/diagonal-exact-uncalibrated.yaml]
    out: exact/observe
  - command: observe
    scenarios: [extra/slalom-exact.yaml, extra/perpendicular-exact.yaml, extra/diagonal-exact.yaml]
    options: {runs: 200}
    out: exact/montecarlo
  - command: validate            # how good eqs. (6) and (7) are
    scenarios: [extra/slalom-exact.yaml, extra/perpendicular-exact.yaml, extra/diagonal-exact.yaml]
    out: validate
  - command: calibrate           # the bench: calibrate, then estimate
    log: ../examples/aquarium/calibration-log.csv
    config: ../examples/aquarium/config.yaml
    options: {sensor: two-spheres}
    out: aquarium/calibration
  - command: estimate
    log: ../examples/aquarium/bench-log.csv
    config: ../examples/aquarium/config.yaml
    out: aquarium/estimate
