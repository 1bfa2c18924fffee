# yaml-language-server: $schema=dataflow.schema.json
#
# DALL-E-Bot's pipeline on the embedded default: a synthetic scene as the camera, classical
# perception, the procedural offline generator, the plan executed on the simulated Panda, and
# the plan and report written to `out/`.
#
#   camera ─► observe ─► segment ─► describe ─► prompt ─► imagine ─► select ─► pose ─► layout ─► project ─► plan ─► arm ─► report
#                ▲                                           ▲          │                                             │
#                │                                           └─resample─┘ (feedback: another batch)                   │
#                └─────────────── after (feedback: the next view, `layout.mode=ar` only) ─────────────────────────────┘
#
# `layout.mode` chooses the method (dall-e-bot, nf, ar, rand-no-coll, geometric); `select`
# takes it as `${layout.mode}`.
name: dallebot
seed: 1
nodes:
  - id: camera
    operator: camera
    source: once
    params: { backend: synthetic, seed: 3, kind: dining }

  - id: observe
    operator: observe
    inputs:
      rgb: { from: camera/rgb }
      depth: { from: camera/depth, trigger: latched }
      info: { from: camera/info, trigger: latched }
      # Each step of the auto-regressive variant ends with the table's next view.
      after: { from: arm/view, feedback: true, max_iterations: 64 }

  - id: segment
    operator: segment
    inputs:
      rgb: { from: observe/rgb }

  - id: describe
    operator: describe
    inputs:
      objects: { from: segment/objects }
      rgb: { from: observe/rgb, trigger: latched }
      info: { from: observe/info, trigger: latched }

  - id: prompt
    operator: prompt
    inputs:
      described: { from: describe/described }

  - id: imagine
    operator: imagine
    inputs:
      prompted: { from: prompt/prompted }
      rgb: { from: observe/rgb, trigger: latched }
      described: { from: describe/described, trigger: latched }
      info: { from: observe/info, trigger: latched }
      # `select.attempts` bounds the batches per goal; an auto-regressive run's steps
      # count in the iterations too.
      resample: { from: select/resample, feedback: true, max_iterations: 64 }
    params: { count: 4 }

  - id: select
    operator: select
    inputs:
      candidates: { from: imagine/candidates }
      described: { from: describe/described, trigger: latched }
      rgb: { from: observe/rgb, trigger: latched }
    params: { attempts: 3, variant: "${layout.mode}" }

  - id: pose
    operator: pose
    inputs:
      selected: { from: select/selected }
      rgb: { from: observe/rgb, trigger: latched }
      described: { from: describe/described, trigger: latched }

  - id: layout
    operator: layout
    inputs:
      transforms: { from: pose/transforms }
      described: { from: describe/described, trigger: latched }

  - id: project
    operator: project
    inputs:
      layout: { from: layout/layout }
      depth: { from: observe/depth, trigger: latched }
      info: { from: observe/info, trigger: latched }
      described: { from: describe/described, trigger: latched }

  - id: plan
    operator: plan
    inputs:
      projected: { from: project/projected }
      layout: { from: layout/layout, trigger: latched }
      described: { from: describe/described, trigger: latched }
      selected: { from: select/selected, trigger: latched }

  - id: arm
    operator: bridge
    inputs:
      plan: { from: plan/plan }
      layout: { from: layout/layout, trigger: latched }
      info: { from: observe/info, trigger: latched }

  - id: report
    operator: report
    inputs:
      executed: { from: arm/executed }
      plan: { from: plan/plan, trigger: latched }
      projected: { from: project/projected, trigger: latched }
      rgb: { from: observe/rgb, trigger: latched }
      info: { from: observe/info, trigger: latched }
      described: { from: describe/described, trigger: latched }
      prompted: { from: prompt/prompted, trigger: latched }
      selected: { from: select/selected, trigger: latched }
      transforms: { from: pose/transforms, trigger: latched }
      layout: { from: layout/layout, trigger: latched }
    params: { out: out }
