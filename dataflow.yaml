# yaml-language-server: $schema=dataflow.schema.json
#
# DALL-E-Bot's pipeline on the embedded default: a synthetic scene as the camera, classical
# perception, the procedural offline generator, the plan executed on the simulated Panda, and
# the plan and report written to `out/`.
#
#   camera ─► segment ─► describe ─► prompt ─► imagine ─► select ─► pose ─► layout ─► project ─► plan ─► arm ─► report
#                                                 ▲          │
#                                                 └─resample─┘ (feedback: another batch)
name: dallebot
seed: 1
nodes:
  - id: camera
    operator: camera
    source: once
    params: { backend: synthetic, seed: 3, kind: dining }

  - id: segment
    operator: segment
    inputs:
      rgb: { from: camera/rgb }

  - id: describe
    operator: describe
    inputs:
      objects: { from: segment/objects }
      rgb: { from: camera/rgb, trigger: latched }

  - id: prompt
    operator: prompt
    inputs:
      described: { from: describe/described }

  - id: imagine
    operator: imagine
    inputs:
      prompted: { from: prompt/prompted }
      rgb: { from: camera/rgb, trigger: latched }
      described: { from: describe/described, trigger: latched }
      info: { from: camera/info, trigger: latched }
      resample: { from: select/resample, feedback: true, max_iterations: 4 }
    params: { count: 4 }

  - id: select
    operator: select
    inputs:
      candidates: { from: imagine/candidates }
      described: { from: describe/described, trigger: latched }
      rgb: { from: camera/rgb, trigger: latched }
    params: { attempts: 3 }

  - id: pose
    operator: pose
    inputs:
      selected: { from: select/selected }
      rgb: { from: camera/rgb, trigger: latched }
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
      depth: { from: camera/depth, trigger: latched }
      info: { from: camera/info, trigger: latched }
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

  - id: report
    operator: report
    inputs:
      executed: { from: arm/executed }
      plan: { from: plan/plan, trigger: latched }
      projected: { from: project/projected, trigger: latched }
      rgb: { from: camera/rgb, trigger: latched }
      info: { from: camera/info, trigger: latched }
      described: { from: describe/described, trigger: latched }
      prompted: { from: prompt/prompted, trigger: latched }
      selected: { from: select/selected, trigger: latched }
      transforms: { from: pose/transforms, trigger: latched }
      layout: { from: layout/layout, trigger: latched }
    params: { out: out }
