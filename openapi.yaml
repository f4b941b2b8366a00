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
      summary: Readiness (database answers, image folder takes a probe file, no storage fault in the last 5 s; calibration and plan loaded), naming the database engine and where the images are.
      responses:
        '200': { description: ready, content: { application/json: { schema: { $ref: '#/components/schemas/Status' } } } }
        '503': { $ref: '#/components/responses/Problem' }
  /:
    get:
      summary: To the pages (303 to /ui/).
      responses:
        '303': { description: see /ui/ }
  /ui/:
    get:
      summary: 'Page: per feature the last verdict, counts today and in the period, Ppk with n, the statement, the tolerance used; per cell its last inspection; the open alerts.'
      description: |
        The pages are server-rendered HTML for people (quality engineers, cell operators), built
        on the same functions as the JSON routes. With tokens configured, a page without the
        viewer cookie answers 303 to /ui/login. Every value from a request or the history is
        escaped. Errors are pages with the API's status.
      parameters: [ { name: days, in: query, schema: { type: integer, minimum: 1, maximum: 3660, default: 7 } } ]
      responses:
        '200': { $ref: '#/components/responses/Page' }
        '303': { description: to /ui/login }
  /ui/login:
    get:
      summary: 'Page: the sign-in form (a viewer or admin token).'
      responses:
        '200': { $ref: '#/components/responses/Page' }
    post:
      summary: Checks the token and keeps it in an HttpOnly, SameSite=Strict cookie.
      requestBody:
        content: { application/x-www-form-urlencoded: { schema: { type: object, properties: { token: { type: string } } } } }
      responses:
        '303': { description: signed in, to /ui/ (Set-Cookie holesight_token) }
        '401': { $ref: '#/components/responses/Page' }
        '403': { $ref: '#/components/responses/Page' }
  /ui/inspections:
    get:
      summary: 'Page: the history with the filters of GET /v1/inspections (feature, part_serial, cell, verdict, since, until), 100 rows a page, keyset cursor, a link to the CSV of the rows shown.'
      responses:
        '200': { $ref: '#/components/responses/Page' }
        '400': { $ref: '#/components/responses/Page' }
        '303': { description: to /ui/login }
  /ui/inspections.csv:
    get:
      summary: The rows of a history page as the CSV of GET /v1/inspections (same filters and cursor).
      responses:
        '200': { description: CSV, content: { text/csv: { schema: { type: string } } } }
        '400': { $ref: '#/components/responses/Page' }
        '303': { description: to /ui/login }
  /ui/inspections/{id}:
    get:
      summary: 'Page: one inspection: provenance, checks against each tolerance, the refusal, measurement and deviations, the overlay.'
      responses:
        '200': { $ref: '#/components/responses/Page' }
        '404': { $ref: '#/components/responses/Page' }
        '303': { description: to /ui/login }
  /ui/inspections/{id}/images/{which}:
    get:
      summary: The images of GET /v1/inspections/{id}/images/{which} with the pages' access.
      responses:
        '200': { description: the image, content: { image/png: { schema: { type: string, format: binary } }, image/tiff: { schema: { type: string, format: binary } } } }
        '404': { $ref: '#/components/responses/Page' }
        '303': { description: to /ui/login }
  /ui/features/{id}:
    get:
      summary: 'Page: the control charts of each characteristic (limits, tolerance lines, violations, calibration and software changes), capability with intervals, the statements, the nominal geometry.'
      parameters: [ { name: days, in: query, schema: { type: integer, minimum: 1, maximum: 3660, default: 7 } } ]
      responses:
        '200': { $ref: '#/components/responses/Page' }
        '404': { $ref: '#/components/responses/Page' }
        '303': { description: to /ui/login }
  /ui/parts/{serial}:
    get:
      summary: 'Page: every feature of one part serial, and the map of its holes (nominal positions, deviation arrows coloured by the share of tolerance used).'
      responses:
        '200': { $ref: '#/components/responses/Page' }
        '303': { description: to /ui/login }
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
  /v1/alignments:
    get:
      summary: 'Where a part serial''s alignment stands, for each part of the plan (or the one named): computed from its stored datum inspections.'
      security: [ { bearer: [] } ]
      parameters:
        - { name: part_serial, in: query, required: true, schema: { type: string } }
        - { name: part, in: query, schema: { type: string } }
      responses:
        '200': { description: the alignments, content: { application/json: { schema: { $ref: '#/components/schemas/AlignmentList' } } } }
        '400': { $ref: '#/components/responses/Problem' }
        '401': { $ref: '#/components/responses/Problem' }
        '403': { $ref: '#/components/responses/Problem' }
        '404': { $ref: '#/components/responses/Problem' }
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
  /v1/features/{id}/spc:
    get:
      summary: Process control of a feature (control charts, run rules, capability, statements).
      description: |
        Points are the last measured inspection per part_serial in time order, the feature's
        masters apart (their inspections are the gauge studies). Individuals and moving ranges
        (I-MR) for `subgroup_size` 1, X̄-R up to 9, X̄-S from 10 (consecutive parts; a last
        incomplete subgroup is left out). Limits come from the feature's baseline when one is set
        (`limits_from: baseline`, Phase II) and otherwise from the points shown (`data`, Phase I).
        Capability: Cp/Cpk from the within σ, Pp/Ppk from the overall σ, 95 % intervals
        (chi-square, Bissell), one-sided for true position and the normal's angle; null below 5
        values, a note below 25. Statements: `shift` (a two-sided CUSUM, k 0.5σ, h 10σ: about one
        false statement in 70 000 parts; a 2σ step is signalled after about 7; a level that does
        not hold for 3 parts is an outlier, not a shift), `drift`
        (Theil-Sen over the last 250 parts, Mann-Kendall p < 0.001, told from a step by BIC), then
        `oscillation` (Nelson 4) or `stable`.
      security: [ { bearer: [] } ]
      parameters:
        - { name: id, in: path, required: true, schema: { type: string } }
        - { name: characteristic, in: query, schema: { type: string }, description: 'comma-separated: dev_x_mm, dev_y_mm, dev_normal_mm, true_position_mm, diameter_dev_mm, normal_dev_deg (the unit may be left off); default all' }
        - { name: since, in: query, schema: { type: string, format: date-time }, description: 'RFC 3339 with an offset, inclusive' }
        - { name: until, in: query, schema: { type: string, format: date-time }, description: 'RFC 3339 with an offset, exclusive' }
        - { name: rules, in: query, schema: { type: string }, description: 'comma-separated rule ids (we-1..we-4, nelson-1..nelson-8) or we, nelson, all; default we' }
      responses:
        '200': { description: the charts, content: { application/json: { schema: { $ref: '#/components/schemas/FeatureSpc' } } } }
        '400': { $ref: '#/components/responses/Problem' }
        '401': { $ref: '#/components/responses/Problem' }
        '403': { $ref: '#/components/responses/Problem' }
        '404': { $ref: '#/components/responses/Problem' }
  /v1/features/{id}/baseline:
    get:
      summary: The baseline in force (frozen control limits).
      security: [ { bearer: [] } ]
      parameters:
        - { name: id, in: path, required: true, schema: { type: string } }
      responses:
        '200': { description: the baseline, content: { application/json: { schema: { $ref: '#/components/schemas/Baseline' } } } }
        '401': { $ref: '#/components/responses/Problem' }
        '403': { $ref: '#/components/responses/Problem' }
        '404': { $ref: '#/components/responses/Problem' }
    put:
      summary: Freeze the control limits of a feature from a range of inspections (admin).
      description: |
        Computes the limits of every characteristic from the points in the range (ids inclusive,
        `since` inclusive, `until` exclusive; any bound may be left open) and freezes them: later
        charts judge against them (Phase II) until the baseline is cleared or superseded. At
        least 20 points (subgroups) are needed. Baselines are kept: a new one supersedes the old.
      security: [ { bearer: [] } ]
      parameters:
        - { name: id, in: path, required: true, schema: { type: string } }
      requestBody:
        required: true
        content: { application/json: { schema: { $ref: '#/components/schemas/BaselineRange' } } }
      responses:
        '201': { description: the baseline set, content: { application/json: { schema: { $ref: '#/components/schemas/Baseline' } } } }
        '400': { $ref: '#/components/responses/Problem' }
        '401': { $ref: '#/components/responses/Problem' }
        '403': { $ref: '#/components/responses/Problem' }
        '404': { $ref: '#/components/responses/Problem' }
    delete:
      summary: Clear the baseline in force (admin); charts return to limits from the data.
      security: [ { bearer: [] } ]
      parameters:
        - { name: id, in: path, required: true, schema: { type: string } }
      responses:
        '204': { description: cleared }
        '401': { $ref: '#/components/responses/Problem' }
        '403': { $ref: '#/components/responses/Problem' }
        '404': { $ref: '#/components/responses/Problem' }
  /v1/alerts:
    get:
      summary: The open alerts across features, newest first (what a plant dashboard polls).
      description: |
        The run-rule violations (default rules) that involve one of each characteristic's last
        `recent` points, and the drift statements and latest shift statement of each
        characteristic; the same objects as `/v1/features/{id}/spc`, each with its feature.
      security: [ { bearer: [] } ]
      parameters:
        - { name: since, in: query, schema: { type: string, format: date-time }, description: 'RFC 3339 with an offset, inclusive' }
        - { name: until, in: query, schema: { type: string, format: date-time }, description: 'RFC 3339 with an offset, exclusive' }
        - { name: recent, in: query, schema: { type: integer, minimum: 1, maximum: 10000 }, description: 'points counted as recent (default 25)' }
      responses:
        '200': { description: the alerts, content: { application/json: { schema: { $ref: '#/components/schemas/Alerts' } } } }
        '400': { $ref: '#/components/responses/Problem' }
        '401': { $ref: '#/components/responses/Problem' }
        '403': { $ref: '#/components/responses/Problem' }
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
        '408': { $ref: '#/components/responses/Problem' }
        '413': { $ref: '#/components/responses/Problem' }
        '422': { description: not measured (stored with verdict error), content: { application/problem+json: { schema: { $ref: '#/components/schemas/MeasurementProblem' } } } }
        '503': { $ref: '#/components/responses/Problem' }
    get:
      summary: History, newest first, keyset pagination; CSV with Accept text/csv or format=csv.
      description: Each filter given narrows the rows; a blank or whitespace-only value (as a form sends it) is no filter.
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
            normal_dev_deg, u_center_inplane_um, u_center_along_normal_um, u_diameter_um,
            u_normal_deg, calibration_hash, spc, alignment_id, aligned_verdict, aligned_dev_x_mm,
            aligned_dev_y_mm, aligned_dev_normal_mm, aligned_true_position_mm,
            aligned_normal_dev_deg ('.' decimals, UTC timestamps, CRLF lines). The aligned_
            columns are a hole's judgement in its part's aligned frame (feature-plan/2), empty until
            its part serial is aligned. The u_
            columns are the measurement's standard uncertainties (k = 1), in the base frame with the
            pose's share where the robot states one, empty for a refusal. `spc`
            lists the run rules the inspection is involved in and the shifts that start at it
            (`we-4 dev_x_mm; shift dev_y_mm`), from the default analysis of its feature's whole
            history.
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
    Page:
      description: An HTML page.
      content: { text/html: { schema: { type: string } } }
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
        database: { type: string, enum: [sqlite, postgresql], description: the database engine of the history }
        images: { type: string, description: 'where the images are: an image folder, or the database''s images table' }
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
            bad_pose, image_decode, image_too_large, bad_query, too_large, request_timeout, not_found,
            method_not_allowed, conflict,
            busy, timeout, storage_unavailable (a full disk, an image folder not writable or the database locked:
            nothing was stored, retry after Retry-After), not_ready, internal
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
        request_id: { type: string, minLength: 1, maxLength: 200, description: 'no control characters' }
        cell: { type: string, default: default, minLength: 1, maxLength: 200 }
        part_serial: { type: string, minLength: 1, maxLength: 200 }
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
        reaim:
          $ref: '#/components/schemas/ReAim'
          description: where the sensor would see the hole best, when the hole was located before the refusal (sensor frame only)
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
        alignment:
          $ref: '#/components/schemas/Alignment'
          description: 'a hole of a part (feature-plan/2) with a part_serial: where its part serial''s alignment stands now (computed from the stored datum inspections)'
        aligned:
          $ref: '#/components/schemas/Aligned'
          description: 'a hole reported aligned (by default every hole of a part but its datums), once its part serial is aligned: the deviations and verdict in the aligned part frame (`deviations`, `checks` and `verdict` above stay those of the fixture frame)'
    Alignment:
      type: object
      additionalProperties: false
      required: [part, part_serial, status, message, method, nominal_base_from_part, datums]
      properties:
        id: { type: integer, description: 'the stored alignment of these datum inspections (absent while pending, and until one is stored)' }
        part: { type: string }
        part_serial: { type: string }
        status: { type: string, enum: [aligned, pending, unaligned], description: 'aligned: every datum measured; pending: a datum not measured yet; unaligned: a datum refused (and never measured)' }
        message: { type: string, description: in words, naming the datums missing or refused }
        method: { type: string, enum: [rps, best_fit] }
        nominal_base_from_part: { $ref: '#/components/schemas/PlanPose' }
        base_from_part: { $ref: '#/components/schemas/PlanPose' }
        shift_mm: { $ref: '#/components/schemas/Vec3', description: 'the part origin''s offset from its nominal, base frame' }
        turn_deg: { type: number, description: the angle the part is turned by from its nominal }
        residual_rms_mm: { type: number, description: 'RMS of the datums'' residuals (0 for a reference point system)' }
        datums:
          type: array
          items:
            type: object
            additionalProperties: false
            required: [feature, fixes, state]
            properties:
              feature: { type: string }
              fixes: { type: array, items: { type: string, enum: [x, y, z, normal] } }
              state: { type: string, enum: [measured, refused, missing] }
              inspection_id: { type: integer, description: 'the inspection that counts: the newest measured one, else the newest refused' }
              refusal: { type: string, description: the refusal's kind and message }
              residuals_mm: { type: array, items: { type: number }, description: per direction fixed, what the alignment leaves of the measured deviation }
    Aligned:
      type: object
      additionalProperties: false
      required: [alignment_id, center_in_part_mm, deviations, checks, verdict]
      properties:
        alignment_id: { type: integer }
        center_in_part_mm: { $ref: '#/components/schemas/Vec3' }
        deviations: { $ref: '#/components/schemas/Deviations', description: 'in the aligned frame: the hole carried to where the fixture holds the part nominally, so center_in_base_mm is measured minus nominal along the base axes with the part at its nominal place' }
        checks: { type: array, items: { $ref: '#/components/schemas/Check' } }
        verdict: { $ref: '#/components/schemas/Verdict' }
        uncertainty:
          type: object
          description: "standard uncertainties (k = 1) of the aligned centre, µm, when the datums state theirs: the hole's own and the placement's (the datums' stated uncertainties along the directions they fix, through the alignment), and their root sum of squares"
          additionalProperties: false
          required: [center_inplane_um, center_along_normal_um, placement_inplane_um, placement_along_normal_um]
          properties:
            center_inplane_um: { type: number, description: 'in total, per in-plane coordinate' }
            center_along_normal_um: { type: number, description: in total }
            placement_inplane_um: { type: number }
            placement_along_normal_um: { type: number }
    PlanPose:
      type: object
      additionalProperties: false
      required: [translation_mm, rpy_deg]
      properties:
        translation_mm: { $ref: '#/components/schemas/Vec3' }
        rpy_deg: { $ref: '#/components/schemas/Vec3', description: 'roll, pitch, yaw about the fixed x, y, z axes (URDF rpy), degrees' }
    AlignmentList:
      type: object
      additionalProperties: false
      required: [part_serial, alignments]
      properties:
        part_serial: { type: string }
        alignments: { type: array, items: { $ref: '#/components/schemas/Alignment' } }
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
      required: [name, parts, features]
      properties:
        name: { type: string }
        parts:
          type: array
          description: 'the parts of a feature-plan/2 (empty for feature-plan/1): nominal base_from_part, alignment (rps or best_fit), datum (feature, fixes), aligned'
          items: { type: object, required: [id, base_from_part, alignment, datum] }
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
              part: { type: string, description: 'the part it is a hole of; center_mm, normal and x_axis are still in the base frame, through the part''s nominal base_from_part' }
              tolerance: { type: object }
              subgroup_size: { type: integer, description: 'parts per subgroup of the control charts (absent: 1)' }
              master:
                type: array
                description: reference parts of certified geometry (gauge studies, kept out of the charts)
                items:
                  type: object
                  required: [part_serial]
                  properties:
                    part_serial: { type: string }
                    center_mm: { $ref: '#/components/schemas/Vec3' }
                    diameter_mm: { type: number }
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
    Characteristic:
      type: string
      enum: [dev_x_mm, dev_y_mm, dev_normal_mm, true_position_mm, diameter_dev_mm, normal_dev_deg]
    LineLimits:
      type: object
      additionalProperties: false
      required: [center, lcl, ucl, sigma]
      properties:
        center: { type: number }
        lcl: { type: number }
        ucl: { type: number }
        sigma: { type: number, description: σ of a plotted point (the zones are center ± k σ) }
    Estimate:
      type: [object, 'null']
      additionalProperties: false
      required: [value, lower, upper]
      properties:
        value: { type: number }
        lower: { type: number }
        upper: { type: number }
    SpcCapability:
      type: [object, 'null']
      additionalProperties: false
      required: [n, mean, sigma_overall, sigma_within, confidence, cp, cpk, pp, ppk, note]
      properties:
        n: { type: integer }
        mean: { type: [number, 'null'] }
        sigma_overall: { type: [number, 'null'] }
        sigma_within: { type: [number, 'null'] }
        confidence: { type: number }
        cp: { $ref: '#/components/schemas/Estimate' }
        cpk: { $ref: '#/components/schemas/Estimate' }
        pp: { $ref: '#/components/schemas/Estimate' }
        ppk: { $ref: '#/components/schemas/Estimate' }
        note: { type: [string, 'null'], description: why an index is null, or that n is below 25 }
    ChartPoint:
      type: object
      additionalProperties: false
      required: [inspection_ids, created_at, value, spread]
      properties:
        inspection_ids: { type: array, items: { type: integer } }
        created_at: { type: string }
        part_serial: { type: string }
        value: { type: number, description: the individual value or the subgroup mean }
        spread: { type: [number, 'null'], description: moving range (from the second point), range or standard deviation }
    CharacteristicSpc:
      type: object
      additionalProperties: false
      required: [characteristic, unit, points, location, zones, spread, sigma_within, spec, capability]
      properties:
        characteristic: { $ref: '#/components/schemas/Characteristic' }
        unit: { type: string, enum: [mm, deg] }
        points: { type: array, items: { $ref: '#/components/schemas/ChartPoint' } }
        location:
          oneOf:
            - { type: 'null' }
            - { $ref: '#/components/schemas/LineLimits' }
        zones:
          type: [object, 'null']
          additionalProperties: false
          required: [one_sigma, two_sigma]
          properties:
            one_sigma: { type: array, items: { type: number }, minItems: 2, maxItems: 2 }
            two_sigma: { type: array, items: { type: number }, minItems: 2, maxItems: 2 }
        spread:
          type: [object, 'null']
          additionalProperties: false
          required: [kind, center, lcl, ucl, sigma]
          properties:
            kind: { type: string, enum: [moving_range, range, std] }
            center: { type: number }
            lcl: { type: number }
            ucl: { type: number }
            sigma: { type: number }
        sigma_within: { type: [number, 'null'] }
        spec:
          type: [object, 'null']
          additionalProperties: false
          required: [lower, upper]
          properties:
            lower: { type: [number, 'null'] }
            upper: { type: [number, 'null'] }
        capability: { $ref: '#/components/schemas/SpcCapability' }
    Violation:
      type: object
      additionalProperties: false
      required: [rule, description, feature, characteristic, inspection_ids, points, first_at, last_at]
      properties:
        rule: { type: string, enum: [we-1, we-2, we-3, we-4, nelson-1, nelson-2, nelson-3, nelson-4, nelson-5, nelson-6, nelson-7, nelson-8] }
        description: { type: string }
        feature: { type: string }
        characteristic: { $ref: '#/components/schemas/Characteristic' }
        inspection_ids: { type: array, items: { type: integer } }
        points: { type: array, items: { type: integer }, description: indices into the characteristic's points }
        first_at: { type: string }
        last_at: { type: string }
    Event:
      type: object
      additionalProperties: false
      required: [kind, inspection_id, created_at, from, to]
      properties:
        kind: { type: string, enum: [calibration, software] }
        inspection_id: { type: integer, description: the first inspection with the new calibration or version }
        created_at: { type: string }
        from: { type: string }
        to: { type: string }
    Forecast:
      type: object
      additionalProperties: false
      required: [estimate, lower, upper]
      properties:
        estimate: { type: number }
        lower: { type: number }
        upper: { type: [number, 'null'], description: null when the rate's interval reaches zero }
    Statement:
      type: object
      additionalProperties: false
      required: [kind, feature, characteristic, text, latest_at, latest_inspection_id, parts]
      properties:
        kind: { type: string, enum: [shift, drift, oscillation, stable] }
        feature: { type: string }
        characteristic: { $ref: '#/components/schemas/Characteristic' }
        text: { type: string }
        latest_at: { type: string }
        latest_inspection_id: { type: integer }
        parts: { type: integer, description: parts the statement rests on }
        since_inspection_id: { type: integer }
        since: { type: string }
        signalled_inspection_id: { type: integer }
        size: { type: number, description: the new level minus the old, in the characteristic's unit }
        size_sigma: { type: number }
        coincides_with: { $ref: '#/components/schemas/Event' }
        rate_per_part: { type: number, description: the characteristic's unit per part }
        rate_sigma: { type: number }
        rate_interval: { type: array, items: { type: number }, minItems: 2, maxItems: 2 }
        p_value: { type: number }
        limit: { type: number, description: the tolerance limit ahead }
        parts_to_limit: { $ref: '#/components/schemas/Forecast' }
        seconds_to_limit: { $ref: '#/components/schemas/Forecast' }
        mean: { type: number }
        sigma_within: { type: number }
    GaugeStudy:
      type: [object, 'null']
      additionalProperties: false
      required: [n, reference_mm, mean_mm, bias_mm, bias_p_value, s_mm, tolerance_mm, cg, cgk, capable]
      properties:
        n: { type: integer }
        reference_mm: { type: number }
        mean_mm: { type: number }
        bias_mm: { type: number }
        bias_p_value: { type: number }
        s_mm: { type: number }
        tolerance_mm: { type: number }
        cg: { type: number, description: 0.2 T / 6s }
        cgk: { type: number, description: (0.1 T - |bias|) / 3s }
        capable: { type: boolean, description: cg and cgk both at least 1.33 }
    MasterStudy:
      type: object
      additionalProperties: false
      description: in the feature's frame, against the master's certified values (T the position zone for x and y, twice the surface offset along the normal, twice the diameter tolerance)
      required: [part_serial, n, x, y, normal, diameter, note]
      properties:
        part_serial: { type: string }
        n: { type: integer }
        x: { $ref: '#/components/schemas/GaugeStudy' }
        y: { $ref: '#/components/schemas/GaugeStudy' }
        normal: { $ref: '#/components/schemas/GaugeStudy' }
        diameter: { $ref: '#/components/schemas/GaugeStudy' }
        note: { type: [string, 'null'] }
    Baseline:
      type: object
      additionalProperties: false
      required: [id, from_id, to_id, since, until, subgroup_size, points, set_at, set_by]
      properties:
        id: { type: integer }
        from_id: { type: [integer, 'null'] }
        to_id: { type: [integer, 'null'] }
        since: { type: [string, 'null'] }
        until: { type: [string, 'null'] }
        subgroup_size: { type: integer }
        points: { type: integer }
        set_at: { type: string }
        set_by: { type: string }
    BaselineRange:
      type: object
      additionalProperties: false
      properties:
        from_id: { type: integer }
        to_id: { type: integer }
        since: { type: string, format: date-time }
        until: { type: string, format: date-time }
    FeatureSpc:
      type: object
      additionalProperties: false
      required: [feature, subgroup_size, chart, limits_from, limits_note, baseline, rules, n, characteristics, violations, statements, events, gauge_studies]
      properties:
        feature: { type: string }
        subgroup_size: { type: integer }
        chart: { type: string, enum: [i-mr, xbar-r, xbar-s] }
        limits_from: { type: string, enum: [baseline, data] }
        limits_note: { type: string }
        baseline:
          oneOf:
            - { type: 'null' }
            - { $ref: '#/components/schemas/Baseline' }
        rules: { type: array, items: { type: string } }
        n: { type: integer, description: parts charted }
        characteristics: { type: array, items: { $ref: '#/components/schemas/CharacteristicSpc' } }
        violations: { type: array, items: { $ref: '#/components/schemas/Violation' } }
        statements: { type: array, items: { $ref: '#/components/schemas/Statement' } }
        events: { type: array, items: { $ref: '#/components/schemas/Event' } }
        gauge_studies: { type: array, items: { $ref: '#/components/schemas/MasterStudy' } }
    Alerts:
      type: object
      additionalProperties: false
      required: [recent, violations, statements]
      properties:
        recent: { type: integer }
        violations: { type: array, items: { $ref: '#/components/schemas/Violation' } }
        statements: { type: array, items: { $ref: '#/components/schemas/Statement' } }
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
        uncertainty:
          description: Always present in new measurements; absent in inspections stored before the service stated it.
          $ref: '#/components/schemas/Uncertainty'
        reaim:
          description: Always present in new measurements; absent in inspections stored before the service stated it.
          $ref: '#/components/schemas/ReAim'
        diagnostics: { $ref: '#/components/schemas/Diagnostics' }
        timings: { $ref: '#/components/schemas/Timings' }
    ReAim:
      description: >-
        The re-aim hint: the sensor pose from which the hole would be seen at the image centre,
        along its normal, at the calibrated stand-off (where the laser lines cross on the optical
        axis), turned from the current orientation by the smallest rotation that takes the
        optical axis there.
      type: object
      additionalProperties: false
      required: [sensor_from_target, standoff_mm, offset_px, view_angle_deg]
      properties:
        sensor_from_target:
          description: The suggested sensor pose in the current sensor frame (maps the suggested frame into the current one), translation in mm.
          $ref: '#/components/schemas/Matrix4'
        standoff_mm: { type: number }
        offset_px: { type: number, description: How far from the principal point the hole is seen now. }
        view_angle_deg: { type: number, description: The angle between the hole's normal and the line of sight now. }
        flange_pose_in_base:
          description: >-
            With a robot: the pose of the configured flange link (base frame) that puts the
            sensor there, in the request's rotation convention (quaternion_wxyz for joints), the
            links left out (the configured ones); it can be sent back as a request's flange_pose.
            Absent in a refusal.
          $ref: '#/components/schemas/FlangePose'
    HoleUncertainty:
      description: Standard uncertainties (k = 1) of the hole, sensor frame.
      type: object
      additionalProperties: false
      required: [center_inplane_um, center_along_normal_um, diameter_um, normal_deg]
      properties:
        center_inplane_um: { type: number, description: 'Of the centre, per in-plane coordinate (the root of the mean of the two in-plane variances), µm.' }
        center_along_normal_um: { type: number, description: 'Of the centre along the normal, µm.' }
        diameter_um: { type: number, description: 'Of the diameter, µm.' }
        normal_deg: { type: number, description: 'Of the normal, per axis (the root of the mean of its two tilt variances), degrees.' }
    Uncertainty:
      description: >-
        Standard uncertainties (k = 1) of the hole from all sources together, and each source:
        the surface plane from the laser points, the rim points about the fitted circle, the
        calibration's stated covariance (null when the calibration file states none) and the
        method's validated residual error.
      type: object
      additionalProperties: false
      required: [center_inplane_um, center_along_normal_um, diameter_um, normal_deg, sources]
      properties:
        center_inplane_um: { type: number }
        center_along_normal_um: { type: number }
        diameter_um: { type: number }
        normal_deg: { type: number }
        sources:
          type: object
          additionalProperties: false
          required: [laser_plane, rim, calibration, method]
          properties:
            laser_plane: { $ref: '#/components/schemas/HoleUncertainty' }
            rim: { $ref: '#/components/schemas/HoleUncertainty' }
            calibration:
              oneOf:
                - { $ref: '#/components/schemas/HoleUncertainty' }
                - { type: 'null' }
            method: { $ref: '#/components/schemas/HoleUncertainty' }
        pose_in_base:
          description: >-
            The robot pose's share in the base frame, as the robot calibration's report states it
            (setting robot_report); absent without one, and for a flange pose.
          type: object
          additionalProperties: false
          required: [center_um, normal_deg]
          properties:
            center_um: { type: number, description: 'Per base-frame coordinate, µm.' }
            normal_deg: { type: number, description: 'Per normal axis, degrees.' }
        in_base:
          description: The totals with the pose's share, for the hole in the base frame (with pose_in_base).
          $ref: '#/components/schemas/HoleUncertainty'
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
        rim_hidden_fraction: { type: number, description: "Fraction of 10° sectors of the rim where the edge traced lies off the rim fitted to it as a whole: not the rim, which something on the surface (a dark film, dirt) hides there (0 for the paper's method). Over 1 - min_rim_coverage is refused as rim_coverage_low." }
        rim_hidden_offset_um: { type: number, description: "The largest offset of such a sector's traced edge from the fitted rim, µm (outside positive)." }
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
        uncertainty_ms: { type: number }
        total_ms: { type: number }
