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
paths:
  /healthz:
    get:
      summary: Liveness.
      responses:
        '200': { description: alive, content: { application/json: { schema: { $ref: '#/components/schemas/Status' } } } }
  /readyz:
    get:
      summary: Readiness (database answers, calibration and plan loaded).
      responses:
        '200': { description: ready, content: { application/json: { schema: { $ref: '#/components/schemas/Status' } } } }
        '503': { $ref: '#/components/responses/Problem' }
  /metrics:
    get:
      summary: Prometheus text format (requests, latencies, inspection outcomes).
      responses:
        '200': { description: metrics, content: { text/plain: { schema: { type: string } } } }
  /v1/features:
    get:
      summary: The feature plan (nominal holes and tolerances).
      security: [ { bearer: [] } ]
      responses:
        '200': { description: the plan, content: { application/json: { schema: { $ref: '#/components/schemas/FeatureList' } } } }
        '401': { $ref: '#/components/responses/Problem' }
        '403': { $ref: '#/components/responses/Problem' }
  /v1/features/{id}/stats:
    get:
      summary: Statistics of a feature over a time window.
      description: |
        Only the last measured inspection per (part_serial, feature) counts. σ is the overall
        sample standard deviation (n - 1), so the indices are Pp / Ppk; null below `min_n`.
      security: [ { bearer: [] } ]
      parameters:
        - { name: id, in: path, required: true, schema: { type: string } }
        - { name: since, in: query, schema: { type: string, format: date-time }, description: 'RFC 3339 with an offset, inclusive' }
        - { name: until, in: query, schema: { type: string, format: date-time }, description: 'RFC 3339 with an offset, exclusive' }
      responses:
        '200': { description: statistics, content: { application/json: { schema: { $ref: '#/components/schemas/Stats' } } } }
        '400': { $ref: '#/components/responses/Problem' }
        '401': { $ref: '#/components/responses/Problem' }
        '403': { $ref: '#/components/responses/Problem' }
        '404': { $ref: '#/components/responses/Problem' }
  /v1/inspections:
    post:
      summary: Inspect one hole (cell controllers).
      description: |
        Idempotent on (cell, request_id): a retry with the same content returns the original
        status and body and stores nothing; other content under the same key is a 409. A 400
        stores nothing; a 422 is a valid request whose capture could not be measured, stored
        with verdict `error`.
      security: [ { bearer: [] } ]
      requestBody:
        required: true
        content:
          multipart/form-data:
            schema:
              type: object
              required: [laser, led, meta]
              properties:
                laser: { type: string, format: binary, description: 'laser image, PNG or TIFF, 8 or 16 bit' }
                led: { type: string, format: binary, description: 'LED image, PNG or TIFF, 8 or 16 bit' }
                meta: { $ref: '#/components/schemas/InspectionMeta' }
      responses:
        '201': { description: measured and judged, content: { application/json: { schema: { $ref: '#/components/schemas/Inspection' } } } }
        '400': { $ref: '#/components/responses/Problem' }
        '401': { $ref: '#/components/responses/Problem' }
        '403': { $ref: '#/components/responses/Problem' }
        '409': { $ref: '#/components/responses/Problem' }
        '413': { $ref: '#/components/responses/Problem' }
        '422': { description: not measured (stored with verdict error), content: { application/problem+json: { schema: { $ref: '#/components/schemas/MeasurementProblem' } } } }
        '503': { $ref: '#/components/responses/Problem' }
    get:
      summary: History, newest first, keyset pagination; CSV with Accept text/csv or format=csv.
      security: [ { bearer: [] } ]
      parameters:
        - { name: feature, in: query, schema: { type: string } }
        - { name: part_serial, in: query, schema: { type: string } }
        - { name: cell, in: query, schema: { type: string } }
        - { name: verdict, in: query, schema: { type: string, enum: [pass, fail, error] } }
        - { name: since, in: query, schema: { type: string, format: date-time }, description: 'RFC 3339 with an offset, inclusive' }
        - { name: until, in: query, schema: { type: string, format: date-time }, description: 'RFC 3339 with an offset, exclusive' }
        - { name: limit, in: query, schema: { type: integer, minimum: 1, maximum: 1000, default: 50 } }
        - { name: cursor, in: query, schema: { type: integer }, description: next_cursor of the previous page }
        - { name: format, in: query, schema: { type: string, enum: [json, csv] } }
      responses:
        '200':
          description: |
            A page of inspections. CSV columns, in order: id, created_at_utc, cell, request_id,
            part_serial, feature, verdict, center_x_base_mm, center_y_base_mm, center_z_base_mm,
            diameter_mm, dev_x_mm, dev_y_mm, dev_normal_mm, true_position_mm, diameter_dev_mm,
            normal_dev_deg, calibration_hash ('.' decimals, UTC timestamps, CRLF lines).
          content:
            application/json: { schema: { $ref: '#/components/schemas/InspectionList' } }
            text/csv: { schema: { type: string } }
        '400': { $ref: '#/components/responses/Problem' }
        '401': { $ref: '#/components/responses/Problem' }
        '403': { $ref: '#/components/responses/Problem' }
  /v1/inspections/{id}:
    get:
      summary: One stored inspection.
      security: [ { bearer: [] } ]
      parameters:
        - { name: id, in: path, required: true, schema: { type: integer } }
      responses:
        '200': { description: the inspection, content: { application/json: { schema: { $ref: '#/components/schemas/Inspection' } } } }
        '401': { $ref: '#/components/responses/Problem' }
        '403': { $ref: '#/components/responses/Problem' }
        '404': { $ref: '#/components/responses/Problem' }
  /v1/inspections/{id}/images/{which}:
    get:
      summary: >-
        The stored laser or LED image as received, or an overlay of what was measured (re-measured
        through the worker pool; for a refused capture, what was seen up to the failing stage).
      security: [ { bearer: [] } ]
      parameters:
        - { name: id, in: path, required: true, schema: { type: integer } }
        - { name: which, in: path, required: true, schema: { type: string, enum: [laser, led, overlay] } }
      responses:
        '200':
          description: the image (laser and LED as received, PNG or TIFF; the overlay is PNG)
          content:
            image/png: { schema: { type: string, format: binary } }
            image/tiff: { schema: { type: string, format: binary } }
        '401': { $ref: '#/components/responses/Problem' }
        '403': { $ref: '#/components/responses/Problem' }
        '404': { $ref: '#/components/responses/Problem' }
        '503': { $ref: '#/components/responses/Problem' }
components:
  securitySchemes:
    bearer: { type: http, scheme: bearer, description: 'tokens from the configuration; roles cell (POST), viewer (GET), admin (all)' }
  responses:
    Problem:
      description: An RFC 9457 problem document.
      content: { application/problem+json: { schema: { $ref: '#/components/schemas/Problem' } } }
  schemas:
    Status:
      type: object
      required: [status]
      properties:
        status: { type: string }
        features: { type: integer }
    Problem:
      type: object
      additionalProperties: false
      required: [type, title, status, detail, kind]
      properties:
        type: { type: string }
        title: { type: string }
        status: { type: integer }
        detail: { type: string }
        kind:
          type: string
          description: >-
            unauthorized, forbidden, multipart, unknown_part, missing_part, duplicate_part, bad_json, unknown_feature,
            bad_pose, image_decode, image_too_large, bad_query, too_large, not_found, conflict, busy,
            timeout, not_ready, internal
    MeasurementProblem:
      type: object
      additionalProperties: false
      required: [type, title, status, detail, stage, kind, inspection_id, inspection]
      properties:
        type: { type: string }
        title: { type: string }
        status: { type: integer }
        detail: { type: string }
        stage: { $ref: '#/components/schemas/Stage' }
        kind: { $ref: '#/components/schemas/ErrorKind' }
        inspection_id: { type: integer }
        inspection: { $ref: '#/components/schemas/Inspection' }
    InspectionMeta:
      type: object
      additionalProperties: false
      required: [request_id, feature]
      description: Exactly one of joints, joints_deg, flange_pose.
      properties:
        request_id: { type: string }
        cell: { type: string, default: default }
        part_serial: { type: string }
        feature: { type: string }
        joints: { type: object, additionalProperties: { type: number }, description: 'rad; mm for prismatic joints' }
        joints_deg: { type: object, additionalProperties: { type: number }, description: 'deg; mm for prismatic joints' }
        flange_pose: { $ref: '#/components/schemas/FlangePose' }
    FlangePose:
      type: object
      additionalProperties: false
      required: [position_mm]
      description: frame_from_flange; exactly one orientation.
      properties:
        frame_link: { type: string, description: "the service's base_link setting when absent" }
        flange_link: { type: string, description: "the service's flange_link setting when absent" }
        position_mm: { $ref: '#/components/schemas/Vec3' }
        quaternion_wxyz: { type: array, items: { type: number }, minItems: 4, maxItems: 4 }
        kuka_abc_deg: { $ref: '#/components/schemas/Vec3' }
        fanuc_wpr_deg: { $ref: '#/components/schemas/Vec3' }
        rotation_vector: { $ref: '#/components/schemas/Vec3' }
    Verdict:
      type: string
      enum: [pass, fail, error]
    Deviations:
      type: object
      additionalProperties: false
      required: [center_in_base_mm, dx_mm, dy_mm, dn_mm, true_position_mm, diameter_mm, normal_deg]
      properties:
        center_in_base_mm: { $ref: '#/components/schemas/Vec3' }
        dx_mm: { type: number, description: along the feature's in-plane x axis }
        dy_mm: { type: number, description: along the feature's in-plane y axis }
        dn_mm: { type: number, description: along the nominal normal (surface offset) }
        true_position_mm: { type: number, description: '2 sqrt(dx^2 + dy^2)' }
        diameter_mm: { type: number, description: measured minus nominal }
        normal_deg: { type: number }
    Check:
      type: object
      additionalProperties: false
      required: [tolerance, value, limit, unit, verdict]
      properties:
        tolerance: { type: string, enum: [position, diameter, normal, surface_offset] }
        value: { type: number }
        limit: { type: number }
        unit: { type: string, enum: [mm, deg] }
        verdict: { $ref: '#/components/schemas/Verdict' }
    MeasureError:
      type: object
      additionalProperties: false
      required: [stage, kind, message]
      properties:
        stage: { $ref: '#/components/schemas/Stage' }
        kind: { $ref: '#/components/schemas/ErrorKind' }
        message: { type: string }
        diagnostics:
          $ref: '#/components/schemas/Diagnostics'
          description: what the measurement saw up to the failing stage (absent when it stopped at decoding)
    Inspection:
      type: object
      additionalProperties: false
      required: [id, created_at, request_id, cell, feature, verdict, checks, calibration_hash, method, software_version]
      properties:
        id: { type: integer }
        created_at: { type: string, format: date-time, description: 'UTC, RFC 3339' }
        request_id: { type: string }
        cell: { type: string }
        part_serial: { type: [string, 'null'] }
        feature: { type: string }
        verdict: { $ref: '#/components/schemas/Verdict' }
        measurement:
          oneOf:
            - { type: 'null' }
            - { $ref: '#/components/schemas/Measurement' }
        deviations:
          oneOf:
            - { type: 'null' }
            - { $ref: '#/components/schemas/Deviations' }
        checks: { type: array, items: { $ref: '#/components/schemas/Check' } }
        error:
          oneOf:
            - { type: 'null' }
            - { $ref: '#/components/schemas/MeasureError' }
        calibration_hash: { type: string, description: 'sha256 of the sensor calibration and URDF it was measured with' }
        method: { type: string, enum: [robust, paper] }
        software_version: { type: string }
    InspectionList:
      type: object
      additionalProperties: false
      required: [items, next_cursor]
      properties:
        items: { type: array, items: { $ref: '#/components/schemas/Inspection' } }
        next_cursor: { type: [integer, 'null'] }
    FeatureList:
      type: object
      additionalProperties: false
      required: [name, features]
      properties:
        name: { type: string }
        features:
          type: array
          items:
            type: object
            required: [id, center_mm, normal, diameter_mm, thickness_mm, x_axis]
            properties:
              id: { type: string }
              center_mm: { $ref: '#/components/schemas/Vec3' }
              normal: { $ref: '#/components/schemas/Vec3' }
              diameter_mm: { type: number }
              thickness_mm: { type: number }
              x_axis: { $ref: '#/components/schemas/Vec3' }
              tolerance: { type: object }
    MeanStd:
      type: [object, 'null']
      properties:
        mean: { type: number }
        std: { type: [number, 'null'] }
    Capability:
      type: object
      additionalProperties: false
      required: [pp, ppk, lsl, usl]
      properties:
        pp: { type: [number, 'null'], description: Pp }
        ppk: { type: [number, 'null'], description: Ppk }
        lsl: { type: [number, 'null'] }
        usl: { type: number }
    Stats:
      type: object
      additionalProperties: false
      required: [feature, count, pass, fail, error, n, min_n, sigma, deviations, capability, values]
      properties:
        feature: { type: string }
        since: { type: [string, 'null'] }
        until: { type: [string, 'null'] }
        count: { type: integer, description: all inspections in the window }
        pass: { type: integer }
        fail: { type: integer }
        error: { type: integer }
        n: { type: integer, description: the sample size (last valid inspection per part_serial) }
        min_n: { type: integer }
        sigma: { type: string }
        deviations:
          type: object
          additionalProperties: { $ref: '#/components/schemas/MeanStd' }
        capability:
          oneOf:
            - { type: 'null' }
            - type: object
              additionalProperties: { $ref: '#/components/schemas/Capability' }
        values:
          type: array
          description: the values in time order, for a control chart
          items:
            type: object
            additionalProperties: false
            required: [id, created_at, part_serial, dev_x_mm, dev_y_mm, true_position_mm, diameter_dev_mm, normal_dev_deg]
            properties:
              id: { type: integer }
              created_at: { type: string }
              part_serial: { type: [string, 'null'] }
              dev_x_mm: { type: number }
              dev_y_mm: { type: number }
              true_position_mm: { type: number }
              diameter_dev_mm: { type: number }
              normal_dev_deg: { type: number }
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
