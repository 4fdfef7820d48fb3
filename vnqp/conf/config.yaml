# vnqp main job. Compose with overrides, e.g. `vnqp gait=bound ocp.hessian=full`;
# sweeps with `vnqp -m gait=trot,bound`. `vnqp --cfg job` prints the resolved config.
defaults:
  - config_schema
  - _self_
  - ocp: default
  # a robot preset sets its OCP's robot, force bounds and CoM height (vnqp/conf/robot/)
  - robot: solo12
  # after ocp: a gait preset may set its own OCP weights (gait/bound.yaml)
  - gait: trot
  - data: default
  # after gait: a sampling scheme (vnqp/conf/sampling/) overrides the gait preset's data.*
  - sampling: null
  - valuenet: default
  - eval: default
  # a randomised scenario (vnqp/conf/eval/scenario/: eval/scenario=robustness)
  - eval/scenario: null
  - experiment: null

# Top-level settings (seed, commands, x64, train_data, eval_seconds, ...) and every group's
# defaults are vnqp.apps.config.Config's; the group files hold presets and comments only.

# The apps' primary configs (vnqp.yaml, vnqp-datagen.yaml, vnqp-train.yaml, vnqp-eval.yaml)
# are this config under the app's job name, with the app's --help text.
hydra:
  job:
    chdir: false
  help:
    app_name: ${hydra.job.name}
    template: |-
      ${hydra.help.header}

      == Config groups: select a preset with group=option ==
      $APP_CONFIG_GROUPS

      == The config: override any field with key=value (these are the defaults) ==
      $CONFIG
      Every field is described in vnqp/conf/ (the comments of <group>/*.yaml) and in the
      dataclasses of vnqp.apps.config; docs/usage.md. Multirun: -m key=a,b.
  # Run directories derive from the overrides, so rerunning the same command resumes.
  run:
    dir: outputs/${hydra.job.name}/${vnqp_run_name:${hydra.job.override_dirname}}
  sweep:
    dir: multirun/${hydra.job.name}
    subdir: ${vnqp_run_name:${hydra.job.override_dirname}}
  # After a multirun: summary.csv / summary.md across its runs (python -m vnqp.apps.sweep DIR).
  callbacks:
    sweep_summary:
      _target_: vnqp.apps.hydra_callbacks.SweepSummary
