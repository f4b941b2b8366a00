openapi: 3.1.0
info:
  title: holesight
  version: 0.1.0
  summary: Hole measurement with a robot-carried laser + LED sensor.
  description: |
    The result shape of one measured capture, shared by `holesight measure`, the replay report
    (`shared/spec/gauge-dataset.md`) and the inspection service. Units are in the field names
    (`_mm`, `_um`, `_deg`, `_px`, `_dn`, `_ms`); lengths without a suffix are mm, angles rad.
    Frames: `shared/spec/sensor-model.md` (sensor = camera optical frame; base = the robot's
    base link).
paths: {}
components:
  schemas:
    Vec3:
      type: array
      items: { type: number }
      minItems: 3
      maxItems: 3
    Matrix4:
      description: 4 x 4 row-major homogeneous transform, translation in mm.
      type: array
      items:
        type: array
        items: { type: number }
        minItems: 4
        maxItems: 4
      minItems: 4
      maxItems: 4
    Frame:
      type: string
      enum: [base, sensor]
    Stage:
      type: string
      enum: [decode, laser_lines, surface_plane, hole_location, rim, fit, quality_gate, consistency, robot]
    ErrorKind:
      type: string
      enum:
        - image_decode
        - image_too_large
        - size_mismatch
        - image_missing
        - laser_image_black
        - laser_line_missing
        - plane_undetermined
        - no_hole
        - hole_cut_by_border
        - led_saturated
        - rim_contrast_low
        - rim_coverage_low
        - fit_failed
        - plane_residual_high
        - circle_residual_high
        - rim_clipped
        - robot_moved
        - bad_pose
    CaptureOutcome:
      description: One capture in the replay-report shape, with the measurement object beside.
      type: object
      additionalProperties: false
      required: [ok]
      properties:
        ok: { type: boolean }
        frame: { $ref: '#/components/schemas/Frame' }
        center_mm: { $ref: '#/components/schemas/Vec3' }
        normal: { $ref: '#/components/schemas/Vec3' }
        diameter_mm: { type: number }
        error: { type: string, description: Why the capture was not measured. }
        stage: { $ref: '#/components/schemas/Stage' }
        kind: { $ref: '#/components/schemas/ErrorKind' }
        measurement: { $ref: '#/components/schemas/Measurement' }
    Measurement:
      type: object
      additionalProperties: false
      required: [method, center_in_sensor_mm, normal_in_sensor, diameter_mm, diagnostics]
      properties:
        method: { type: string, enum: [robust, paper] }
        center_in_sensor_mm: { $ref: '#/components/schemas/Vec3' }
        normal_in_sensor:
          description: Unit normal out of the material towards the sensor.
          $ref: '#/components/schemas/Vec3'
        diameter_mm: { type: number }
        center_in_base_mm: { $ref: '#/components/schemas/Vec3' }
        normal_in_base: { $ref: '#/components/schemas/Vec3' }
        base_from_sensor: { $ref: '#/components/schemas/Matrix4' }
        diagnostics: { $ref: '#/components/schemas/Diagnostics' }
        timings: { $ref: '#/components/schemas/Timings' }
    LineDiagnostics:
      type: object
      additionalProperties: false
      required: [points_detected, points_used, peak_level_dn, clipped_px]
      properties:
        points_detected: { type: integer }
        points_used: { type: integer, description: Points used by the surface plane fit. }
        peak_level_dn: { type: number }
        clipped_px: { type: integer }
        gap_mismatch_px:
          description: Deepest stripe centre on the surface inside the LED rim, px; null when the line does not cross the hole.
          type: [number, 'null']
    Diagnostics:
      type: object
      additionalProperties: false
      required: [laser_x, laser_y, plane_rms_um, rim_points, rim_points_used, rim_coverage, fit_rms_um]
      properties:
        laser_x: { $ref: '#/components/schemas/LineDiagnostics' }
        laser_y: { $ref: '#/components/schemas/LineDiagnostics' }
        laser_clipped_px: { type: integer }
        plane_rms_um: { type: number }
        rim_rays: { type: integer }
        rim_points: { type: integer }
        rim_points_used: { type: integer }
        rim_coverage: { type: number, description: Fraction of 10° sectors of the rim holding used points. }
        fit_rms_um: { type: number }
        rim_contrast_dn: { type: number }
        rim_clipped_fraction: { type: number }
        full_scale_dn: { type: number }
        hole_center_px:
          type: array
          items: { type: number }
          minItems: 2
          maxItems: 2
        other_holes_px:
          type: array
          items:
            type: array
            items: { type: number }
            minItems: 2
            maxItems: 2
        view_angle_deg: { type: number }
        warnings:
          type: array
          items: { type: string }
    Timings:
      type: object
      additionalProperties: false
      properties:
        decode_ms: { type: number }
        laser_ms: { type: number }
        hole_ms: { type: number }
        rim_ms: { type: number }
        plane_ms: { type: number }
        fit_ms: { type: number }
        total_ms: { type: number }
