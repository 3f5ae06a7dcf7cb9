openapi: 3.1.0
info:
  title: facesynth
  version: 0.9.0
  summary: Textured 3D heads from statistical local feature models (after Zhang & Badler).
  license:
    name: MIT OR Apache-2.0
    identifier: MIT OR Apache-2.0
  description: |
    A stateless service that synthesizes textured 3D heads as glTF binary files (`.glb`)
    from a model bundle: four local features (eyes, nose, mouth, chin), each controlled by
    anthropometric measurements (mm, degrees) and texture attributes, blended into a base
    head. `docs/api.md` explains the ideas; this document is the contract.

    **Bodies.** Requests are JSON (`Content-Type: application/json`; a `charset` other
    than UTF-8 is refused) of at most 64 KiB. Unknown members are refused, never ignored;
    out-of-range values are refused, never clamped. Errors are
    `application/problem+json` (RFC 9457) with `type`, `title`, `status`, `detail` and,
    when one member of the request body is at fault, `pointer` (a JSON pointer, RFC 6901,
    into the body). Unknown routes answer `404` and known routes with the wrong method
    `405` (with `Allow`), both as problems; with API keys configured, every path under
    `/v1/` without a valid key is `401` first, so the routes do not show. On every path,
    an HTTP/1.1 request without a `Host` header, any request with two, or one whose
    `Host` is not a host and optional port, is `400` (`bad-host`, RFC 9112 §3.2).

    **Determinism and caching.** The same request to the same bundle gives a
    byte-identical `.glb`. Its `ETag` is a strong validator computed from the program
    version, the bundle id and the canonical request (the request re-serialized with
    the output options filled in and what changes nothing left out, lists that are sets
    sorted; docs/api.md gives the rules), without synthesizing; `If-None-Match` with it
    answers `304` without doing the work. A `.glb` is served `Cache-Control: public,
    max-age=31536000, immutable`: because the ETag includes the bundle id, a new bundle
    gives new ETags, so treat a (bundle, request) pair as the identity of a file, like a
    versioned URL. `GET /v1/model` and `GET /v1/examples/{id}` are `no-cache` with an
    ETag (revalidate).

    **Load.** Synthesis runs on a fixed pool of worker threads behind a global limit
    of concurrent synthesis requests (`FACESYNTH_MAX_CONCURRENCY`); a request that finds
    every slot taken is answered `503` (`overloaded`) at once with `Retry-After`, rather
    than queued; a request that would be refused with a 4xx gets that 4xx, busy or not. A request that takes longer than `FACESYNTH_REQUEST_TIMEOUT_MS` is
    answered `504`, or `408` (with `Connection: close`) when the service was still
    waiting for more of its body then. Until the bundle is open, `/readyz` and `/v1/*` answer `503`
    (`not-ready`), but a body no model could take (malformed JSON, the wrong content type,
    an unknown member) gets its 4xx at once; `/healthz` answers from the first moment.

    **Request ids.** Every response carries `X-Request-Id`: the caller's (1–128 visible
    ASCII characters) or a new one. It is in every log line about the request.

    **API keys.** When the service is started with `FACESYNTH_API_KEYS_FILE`, every
    `/v1/*` route needs `Authorization: Bearer <key>` or `X-API-Key: <key>` (else
    `401`); `/`, `/healthz`, `/readyz`, `/metrics` and `/openapi.yaml` stay open.

    **Examples.** A request example and the response example of the same name go
    together: that request gets that status (and, for a problem, that `type` and
    `pointer`); a request example that no response example names gets `200`. An example
    whose body is not JSON carries it as text in `x-raw-body`.
servers:
  - url: http://127.0.0.1:8080
    description: the default address of `facesynth serve`
tags:
  - name: synthesis
  - name: model
  - name: operations
security:
  - {}
  - bearer: []
  - apiKey: []
paths:
  /v1/synthesize:
    post:
      tags: [synthesis]
      operationId: synthesize
      summary: Synthesize a head
      description: |
        Every member is optional: `{}` is the average head at level 2 with a PNG texture.
        A feature listed in `features` is re-synthesized from its controls; the others keep
        the base's shape and texture. `random` draws the unspecified controls of the listed
        features' measurements from the examples' joint Gaussian (conditioned on the specified ones).
      parameters:
        - $ref: '#/components/parameters/IfNoneMatch'
        - $ref: '#/components/parameters/RequestId'
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/SynthesizeRequest'
            examples:
              average:
                summary: The average head
                value: {}
              controls:
                summary: A wider, taller, redder and exaggerated nose; a caricatured mouth
                value:
                  features:
                    nose:
                      measurements:
                        nose_width: 36.5
                      normalized:
                        nose_height: 0.93
                      texture:
                        nose_redness: 0.6
                      caricature: 1.3
                    mouth:
                      caricature: 1.5
              from_example:
                summary: S012 with a 30 mm chin and the eyes drawn at random
                value:
                  base: S012
                  features:
                    chin:
                      measurements:
                        chin_height: 30
                  random:
                    seed: 7
                    features: [eyes]
              random:
                summary: A random plausible face (same seed, same face)
                value:
                  random:
                    seed: 42
              level1_jpeg:
                summary: The coarser level-1 mesh with a JPEG texture
                value:
                  output:
                    level: 1
                    texture:
                      format: jpeg
                      quality: 80
              malformed:
                summary: Not JSON
                x-raw-body: '{"base": "average",'
              not_a_number:
                summary: A NaN literal where a number belongs
                x-raw-body: '{"features": {"nose": {"measurements": {"nose_width": NaN}}}}'
              unknown_member:
                summary: A misspelt member
                value:
                  bsae: average
              unknown_measurement:
                summary: A measurement the nose does not have
                value:
                  features:
                    nose:
                      measurements:
                        nose_wdth: 36
              wrong_type:
                summary: A string where a number belongs
                value:
                  features:
                    nose:
                      caricature: large
              out_of_range:
                summary: A nose far wider than any in the population
                value:
                  features:
                    nose:
                      measurements:
                        nose_width: 90
              twice:
                summary: One measurement given both in mm and normalized
                value:
                  features:
                    nose:
                      measurements:
                        nose_width: 36
                      normalized:
                        nose_width: 0.8
              bad_caricature:
                summary: A caricature factor that is not positive
                value:
                  features:
                    mouth:
                      caricature: 0
              bad_level:
                summary: A mesh level the model does not have
                value:
                  output:
                    level: 7
              bad_quality:
                summary: A JPEG quality that is not an integer
                value:
                  output:
                    texture:
                      format: jpeg
                      quality: 50.5
              unknown_example:
                summary: A base that is no example
                value:
                  base: S999
      responses:
        '200':
          $ref: '#/components/responses/Glb'
        '304':
          $ref: '#/components/responses/NotModified'
        '400':
          description: The body is not JSON.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
              examples:
                malformed:
                  value:
                    type: https://facesynth.invalid/problems/malformed-json
                    title: Malformed JSON
                    status: 400
                    detail: EOF while parsing a value at line 1 column 19
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          description: The base or a transfer source is no example or preset of the model.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
              examples:
                unknown_example:
                  value:
                    type: https://facesynth.invalid/problems/not-found
                    title: Not found
                    status: 404
                    detail: no example "S999" in this model; use "average" or an id from /v1/model
                    pointer: /base
        '413':
          $ref: '#/components/responses/BodyTooLarge'
        '415':
          $ref: '#/components/responses/UnsupportedMediaType'
        '422':
          description: |
            The body is JSON but not an acceptable request: an unknown member, feature,
            measurement or attribute; a wrong type (`null` included: leave a member out
            for its default); a number that is not finite or outside its accepted range;
            measurements of one feature that are each in range but ask together for an
            implausible shape; a
            measurement given twice; a caricature factor outside (0, 4]. `type` is
            `invalid-field` or `out-of-range`, `pointer` names the member.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
              examples:
                not_a_number:
                  value:
                    type: https://facesynth.invalid/problems/out-of-range
                    title: Value out of the accepted range
                    status: 422
                    detail: '`NaN` is not a number: values must be finite'
                    pointer: /features/nose/measurements/nose_width
                unknown_member:
                  value:
                    type: https://facesynth.invalid/problems/invalid-field
                    title: Invalid field
                    status: 422
                    detail: unknown field `bsae`, expected one of `base`, `features`, `random`, `output`
                    pointer: /bsae
                unknown_measurement:
                  value:
                    type: https://facesynth.invalid/problems/invalid-field
                    title: Invalid field
                    status: 422
                    detail: unknown measurement "nose_wdth"; /v1/model lists the nose's
                    pointer: /features/nose/measurements/nose_wdth
                wrong_type:
                  value:
                    type: https://facesynth.invalid/problems/invalid-field
                    title: Invalid field
                    status: 422
                    detail: 'invalid type: string "large", expected a number'
                    pointer: /features/nose/caricature
                out_of_range:
                  value:
                    type: https://facesynth.invalid/problems/out-of-range
                    title: Value out of the accepted range
                    status: 422
                    detail: nose_width = 90 mm is outside the accepted range 17.6341–51.7155 mm
                    pointer: /features/nose/measurements/nose_width
                contradicting:
                  value:
                    type: https://facesynth.invalid/problems/out-of-range
                    title: Value out of the accepted range
                    status: 422
                    detail: "the chin measurements given (mandible_half_length, mandibular_arc) ask for a shape 55.57 SD from the examples' mean (Mahalanobis distance over the feature's 7 eigenmeshes), where 5.56 SD is accepted (the χ² tail of ±4 SD for one): they contradict each other; mandibular_arc = 131 mm is the most at odds with the rest (without it the shape is accepted); give fewer, or values nearer each other's proportions"
                    pointer: /features/chin/measurements/mandibular_arc
                twice:
                  value:
                    type: https://facesynth.invalid/problems/invalid-field
                    title: Invalid field
                    status: 422
                    detail: nose_width is given both in real units and normalized
                    pointer: /features/nose/normalized/nose_width
                bad_caricature:
                  value:
                    type: https://facesynth.invalid/problems/out-of-range
                    title: Value out of the accepted range
                    status: 422
                    detail: the caricature factor must be in (0, 4], got 0
                    pointer: /features/mouth/caricature
                bad_level:
                  value:
                    type: https://facesynth.invalid/problems/out-of-range
                    title: Value out of the accepted range
                    status: 422
                    detail: the mesh level must be 0, 1 or 2, got 7
                    pointer: /output/level
                bad_quality:
                  value:
                    type: https://facesynth.invalid/problems/invalid-field
                    title: Invalid field
                    status: 422
                    detail: 'invalid type: number `50.5`, expected an integer from 1 to 100'
                    pointer: /output/texture/quality
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
        '408':
          $ref: '#/components/responses/BodyTimeout'
        '504':
          $ref: '#/components/responses/Timeout'
  /v1/transfer:
    post:
      tags: [synthesis]
      operationId: transfer
      summary: Transfer features from examples or presets into a face
      description: |
        `source` is the face the features go into (a synthesize request without `output`;
        default the average head). Each item takes one feature from an example or a preset:
        `mode: measurements` (default, the paper's transfer) re-synthesizes the source's
        feature with the target's measurements and attributes; `mode: exact` copies the
        target's own feature (an example's fitted vertices and texture pixels, a preset's
        coefficients) and blends it in (beside other edited features its border also takes
        a share of their changes). Each feature may be transferred once.
      parameters:
        - $ref: '#/components/parameters/IfNoneMatch'
        - $ref: '#/components/parameters/RequestId'
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/TransferRequest'
            examples:
              exact_and_preset:
                summary: S003's own nose and a mouth preset into S012
                value:
                  source:
                    base: S012
                  features:
                    - feature: nose
                      from:
                        example: S003
                      shape: true
                      texture: true
                      mode: exact
                    - feature: mouth
                      from:
                        preset: mouth-3
                      mode: measurements
                  output:
                    level: 2
              shape_only:
                summary: Only the shape of S003's chin, by measurements, into the average head
                value:
                  features:
                    - feature: chin
                      from:
                        example: S003
                      texture: false
              missing_features:
                summary: No list of features
                value:
                  source:
                    base: S012
              both_sources:
                summary: An example and a preset at once
                value:
                  features:
                    - feature: nose
                      from:
                        example: S003
                        preset: nose-1
              wrong_preset:
                summary: A mouth preset given for the nose
                value:
                  features:
                    - feature: nose
                      from:
                        preset: mouth-1
              twice:
                summary: The same feature transferred twice
                value:
                  features:
                    - feature: nose
                      from:
                        example: S003
                    - feature: nose
                      from:
                        example: S004
              unknown_preset:
                summary: A preset the model does not have
                value:
                  features:
                    - feature: nose
                      from:
                        preset: nose-99
      responses:
        '200':
          $ref: '#/components/responses/Glb'
        '304':
          $ref: '#/components/responses/NotModified'
        '400':
          $ref: '#/components/responses/MalformedJson'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          description: A source is no example or preset of the model.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
              examples:
                unknown_preset:
                  value:
                    type: https://facesynth.invalid/problems/not-found
                    title: Not found
                    status: 404
                    detail: no preset "nose-99" in this model
                    pointer: /features/0/from/preset
        '413':
          $ref: '#/components/responses/BodyTooLarge'
        '415':
          $ref: '#/components/responses/UnsupportedMediaType'
        '422':
          description: The body is JSON but not an acceptable request (see synthesize).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
              examples:
                missing_features:
                  value:
                    type: https://facesynth.invalid/problems/invalid-field
                    title: Invalid field
                    status: 422
                    detail: missing field `features`
                    pointer: /features
                both_sources:
                  value:
                    type: https://facesynth.invalid/problems/invalid-field
                    title: Invalid field
                    status: 422
                    detail: give exactly one of `example` and `preset`
                    pointer: /features/0/from
                wrong_preset:
                  value:
                    type: https://facesynth.invalid/problems/invalid-field
                    title: Invalid field
                    status: 422
                    detail: mouth-1 is a mouth preset, not a nose one
                    pointer: /features/0/from/preset
                twice:
                  value:
                    type: https://facesynth.invalid/problems/invalid-field
                    title: Invalid field
                    status: 422
                    detail: nose is transferred twice; give each feature once
                    pointer: /features/1/feature
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
        '408':
          $ref: '#/components/responses/BodyTimeout'
        '504':
          $ref: '#/components/responses/Timeout'
  /v1/model:
    get:
      tags: [model]
      operationId: describeModel
      summary: Everything a client needs to build a form
      description: |
        The bundle id, the mesh levels, the texture size, the four features with their
        measurements, texture attributes (population statistics and accepted ranges) and
        presets, and the examples. Objects may gain members; clients ignore the ones they
        do not know. Sent gzip-coded to a client whose Accept-Encoding takes gzip (about a
        quarter of the size), under an ETag of its own.
      parameters:
        - $ref: '#/components/parameters/IfNoneMatch'
        - $ref: '#/components/parameters/RequestId'
        - name: Accept-Encoding
          in: header
          required: false
          description: '`gzip` (or `x-gzip`, or `*`) with a q-value above 0 for the gzip-coded body.'
          schema:
            type: string
      responses:
        '200':
          description: The model.
          headers:
            ETag:
              $ref: '#/components/headers/ETag'
            Cache-Control:
              $ref: '#/components/headers/CacheControlRevalidate'
            Content-Encoding:
              description: '`gzip` when the body is gzip-coded; absent otherwise.'
              schema:
                const: gzip
            Vary:
              description: '`accept-encoding`: the body depends on it.'
              schema:
                const: accept-encoding
            X-Request-Id:
              $ref: '#/components/headers/RequestId'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ModelDescription'
        '304':
          $ref: '#/components/responses/NotModified'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '503':
          $ref: '#/components/responses/NotReady'
  /v1/examples/{id}:
    get:
      tags: [model]
      operationId: getExample
      summary: One example person of the model
      parameters:
        - name: id
          in: path
          required: true
          description: An example id from `GET /v1/model`.
          schema:
            type: string
          examples:
            known:
              value: S001
            unknown:
              value: S999
        - $ref: '#/components/parameters/IfNoneMatch'
        - $ref: '#/components/parameters/RequestId'
      responses:
        '200':
          description: The example's demographics, all 52 measurements and 30 attributes.
          headers:
            ETag:
              $ref: '#/components/headers/ETag'
            Cache-Control:
              $ref: '#/components/headers/CacheControlRevalidate'
            X-Request-Id:
              $ref: '#/components/headers/RequestId'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Example'
              examples:
                known:
                  value:
                    id: S001
                    sex: female
                    age: 18.7
                    ancestry: caucasian
                    measurements:
                      nose_width: 30.128631121450518
                    attributes:
                      nose_redness: 0.2403
        '304':
          $ref: '#/components/responses/NotModified'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          description: No example has this id.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
              examples:
                unknown:
                  value:
                    type: https://facesynth.invalid/problems/not-found
                    title: Not found
                    status: 404
                    detail: no example `S999`; GET /v1/model lists the example ids
        '503':
          $ref: '#/components/responses/NotReady'
  /healthz:
    get:
      tags: [operations]
      operationId: health
      summary: The process is alive
      security: []
      responses:
        '200':
          description: Alive (answers before the bundle is open).
          headers:
            X-Request-Id:
              $ref: '#/components/headers/RequestId'
          content:
            application/json:
              schema:
                type: object
                required: [status]
                additionalProperties: false
                properties:
                  status:
                    const: ok
              example:
                status: ok
  /readyz:
    get:
      tags: [operations]
      operationId: ready
      summary: The bundle is open and the model loaded
      security: []
      responses:
        '200':
          description: Ready to synthesize.
          headers:
            X-Request-Id:
              $ref: '#/components/headers/RequestId'
          content:
            application/json:
              schema:
                type: object
                required: [status, bundle]
                additionalProperties: false
                properties:
                  status:
                    const: ready
                  bundle:
                    $ref: '#/components/schemas/BundleId'
              example:
                status: ready
                bundle: bc1c6313fde674e867039a47f269d476b6390ea6dbedb1c8d57d18f9e140b234
        '503':
          description: |
            `not-ready`: the bundle is still being opened (with `Retry-After`);
            `shutting-down`: the replica is in its shutdown delay
            (`FACESYNTH_SHUTDOWN_DELAY_MS`) and should get no new traffic, though it still
            answers every other route.
          headers:
            Retry-After:
              $ref: '#/components/headers/RetryAfter'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
              examples:
                not_ready:
                  value:
                    type: https://facesynth.invalid/problems/not-ready
                    title: Service not ready
                    status: 503
                    detail: the model bundle is still being opened; retry after the delay in Retry-After
                shutting_down:
                  value:
                    type: https://facesynth.invalid/problems/shutting-down
                    title: Service shutting down
                    status: 503
                    detail: this replica is stopping and takes no new traffic; send requests to another
  /metrics:
    get:
      tags: [operations]
      operationId: metrics
      summary: Prometheus metrics
      description: |
        OpenMetrics text: `http_requests_total{route,method,status}`,
        `http_request_duration_seconds{route}` (histogram), `synthesis_stage_seconds{stage}`
        (histogram; stages `resolve`, `shape`, `texture`, `encode_texture`, `write_glb`),
        `glb_bytes` (histogram), `http_requests_in_flight`, `synthesis_jobs_in_flight`,
        `overload_rejections_total`.
      security: []
      responses:
        '200':
          description: The metrics.
          content:
            application/openmetrics-text:
              schema:
                type: string
  /openapi.yaml:
    get:
      tags: [operations]
      operationId: openapi
      summary: This document
      security: []
      parameters:
        - $ref: '#/components/parameters/IfNoneMatch'
      responses:
        '200':
          description: The OpenAPI document (this file, byte for byte).
          headers:
            ETag:
              $ref: '#/components/headers/ETag'
            Cache-Control:
              $ref: '#/components/headers/CacheControlRevalidate'
          content:
            application/yaml:
              schema:
                description: An OpenAPI 3.1 document, in YAML.
                type: object
                required: [openapi, info, paths]
        '304':
          $ref: '#/components/responses/NotModified'
  /:
    get:
      tags: [operations]
      operationId: index
      summary: The web page
      security: []
      responses:
        '200':
          description: The web front end.
          content:
            text/html:
              schema:
                type: string
components:
  securitySchemes:
    bearer:
      type: http
      scheme: bearer
      description: An API key from the service's keys file, when it has one.
    apiKey:
      type: apiKey
      in: header
      name: X-API-Key
      description: The same key in its own header.
  parameters:
    IfNoneMatch:
      name: If-None-Match
      in: header
      required: false
      description: |
        An ETag from an earlier response (or a comma-separated list of them); when one
        matches, the answer is `304` without a body. `*` matches on the GET routes; on
        `POST /v1/synthesize` and `POST /v1/transfer` it does not (whether a request has a
        representation at all is known only once it is resolved), so the request is served.
        On the POST routes this departs from RFC 9110 §13.1.2, which answers a match on a
        method other than GET or HEAD with `412`: the POST routes are free of side effects
        (the same request names the same file, like a GET of a versioned URL), and a client
        revalidating a face it holds wants the `304`. `If-Match`, `If-Modified-Since`
        and `If-Unmodified-Since` are not used and are ignored.
      schema:
        type: string
    RequestId:
      name: X-Request-Id
      in: header
      required: false
      description: |
        The caller's request id. A value of 1–128 visible ASCII characters (`^[!-~]{1,128}$`)
        is echoed in the response and the logs; any other value is not refused but replaced
        by a new id, as when the header is absent.
      schema:
        type: string
  headers:
    ETag:
      description: Strong validator from the program version, the bundle id and the canonical request (on `/v1/model`, and the content coding).
      schema:
        type: string
        pattern: '^"[0-9a-f]{64}"$'
    CacheControlImmutable:
      description: '`public, max-age=31536000, immutable`'
      schema:
        const: public, max-age=31536000, immutable
    CacheControlRevalidate:
      description: '`no-cache`: revalidate with the ETag.'
      schema:
        const: no-cache
    ContentDisposition:
      description: '`inline; filename="face-<first 12 characters of the ETag>.glb"`'
      schema:
        type: string
        pattern: '^inline; filename="face-[0-9a-f]{12}\.glb"$'
    RequestId:
      description: The caller's X-Request-Id, or a new one.
      schema:
        type: string
        pattern: '^[!-~]{1,128}$'
    RetryAfter:
      description: Seconds to wait before retrying.
      schema:
        type: string
        pattern: '^[0-9]+$'
    Allow:
      description: The methods the route accepts.
      schema:
        type: string
  responses:
    Glb:
      description: |
        The head as glTF 2.0 binary: one mesh (POSITION in metres, +Y up, face towards +Z;
        NORMAL; TEXCOORD_0; indices; vertices duplicated along the texture seam at the back),
        one material whose base colour texture is the embedded 800 × 505 cylindrical image.
        `asset.extras.facesynth` is the provenance (see `Provenance`): posting its
        `request` again to the same bundle gives the same bytes.
      headers:
        ETag:
          $ref: '#/components/headers/ETag'
        Cache-Control:
          $ref: '#/components/headers/CacheControlImmutable'
        Content-Disposition:
          $ref: '#/components/headers/ContentDisposition'
        X-Request-Id:
          $ref: '#/components/headers/RequestId'
      content:
        model/gltf-binary:
          schema:
            type: string
            contentMediaType: model/gltf-binary
    NotModified:
      description: '`If-None-Match` matched: the caller has this response already. No body.'
      headers:
        ETag:
          $ref: '#/components/headers/ETag'
        Cache-Control:
          description: As on the `200`.
          schema:
            type: string
        X-Request-Id:
          $ref: '#/components/headers/RequestId'
    MalformedJson:
      description: The body is not JSON.
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
          example:
            type: https://facesynth.invalid/problems/malformed-json
            title: Malformed JSON
            status: 400
            detail: trailing comma at line 1 column 20
    Unauthorized:
      description: API keys are configured and the request has none of them.
      headers:
        WWW-Authenticate:
          schema:
            const: Bearer
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
          example:
            type: https://facesynth.invalid/problems/unauthorized
            title: Missing or wrong API key
            status: 401
            detail: 'this service needs an API key: send `Authorization: Bearer <key>` or `X-API-Key: <key>`'
    BodyTooLarge:
      description: The body is over 64 KiB (refused from the request head when its Content-Length says so).
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
          example:
            type: https://facesynth.invalid/problems/body-too-large
            title: Request body too large
            status: 413
            detail: the request body is over the limit of 64 KiB
    UnsupportedMediaType:
      description: The body is not declared `application/json` (or declares a charset other than UTF-8, or a Content-Encoding other than `identity`).
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
          example:
            type: https://facesynth.invalid/problems/unsupported-media-type
            title: Unsupported media type
            status: 415
            detail: Content-Type `text/plain` is not accepted; send `application/json`
    Internal:
      description: A bug (logged at error level with the request id). No input is meant to cause it.
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
    Unavailable:
      description: |
        `overloaded`: every synthesis slot is taken (retry after `Retry-After` seconds);
        `not-ready`: the bundle is still being opened.
      headers:
        Retry-After:
          $ref: '#/components/headers/RetryAfter'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
          examples:
            overloaded:
              value:
                type: https://facesynth.invalid/problems/overloaded
                title: Service overloaded
                status: 503
                detail: every synthesis slot is busy; retry after the delay in Retry-After
            not_ready:
              value:
                type: https://facesynth.invalid/problems/not-ready
                title: Service not ready
                status: 503
                detail: the model bundle is still being opened; retry after the delay in Retry-After
    NotReady:
      description: The bundle is still being opened.
      headers:
        Retry-After:
          $ref: '#/components/headers/RetryAfter'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
          example:
            type: https://facesynth.invalid/problems/not-ready
            title: Service not ready
            status: 503
            detail: the model bundle is still being opened; retry after the delay in Retry-After
    Timeout:
      description: The request took longer than the service's timeout.
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
          example:
            type: https://facesynth.invalid/problems/timeout
            title: Request timed out
            status: 504
            detail: the request took longer than the service's limit of 10000 ms
    BodyTimeout:
      description: >-
        The timeout ran out while the service was waiting for more of the request
        body (the client stalled). The connection is closed after this response.
      headers:
        Connection:
          description: Always `close`.
          schema:
            type: string
            enum: [close]
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
          example:
            type: https://facesynth.invalid/problems/body-timeout
            title: Request body not received in time
            status: 408
            detail: the request body had not all arrived when the service's limit of 10000 ms ran out
    MethodNotAllowed:
      description: The route exists but not with this method.
      headers:
        Allow:
          $ref: '#/components/headers/Allow'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
          example:
            type: https://facesynth.invalid/problems/method-not-allowed
            title: Method not allowed
            status: 405
            detail: GET is not allowed on /v1/synthesize; the Allow header lists the methods
    UnknownRoute:
      description: No such route.
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/Problem'
          example:
            type: https://facesynth.invalid/problems/not-found
            title: Not found
            status: 404
            detail: no route /v2/synthesize; GET /openapi.yaml lists the routes
  schemas:
    FeatureId:
      type: string
      enum: [eyes, nose, mouth, chin]
    BundleId:
      description: The bundle's content hash (blake3, hex).
      type: string
      pattern: '^[0-9a-f]{64}$'
    Problem:
      description: RFC 9457 problem details.
      type: object
      required: [type, title, status, detail]
      additionalProperties: false
      properties:
        type:
          type: string
          enum:
            - https://facesynth.invalid/problems/malformed-json
            - https://facesynth.invalid/problems/bad-host
            - https://facesynth.invalid/problems/unauthorized
            - https://facesynth.invalid/problems/not-found
            - https://facesynth.invalid/problems/method-not-allowed
            - https://facesynth.invalid/problems/body-too-large
            - https://facesynth.invalid/problems/unsupported-media-type
            - https://facesynth.invalid/problems/invalid-field
            - https://facesynth.invalid/problems/out-of-range
            - https://facesynth.invalid/problems/overloaded
            - https://facesynth.invalid/problems/not-ready
            - https://facesynth.invalid/problems/shutting-down
            - https://facesynth.invalid/problems/timeout
            - https://facesynth.invalid/problems/body-timeout
            - https://facesynth.invalid/problems/internal
        title:
          type: string
        status:
          type: integer
          minimum: 400
          maximum: 599
        detail:
          type: string
        pointer:
          description: JSON pointer (RFC 6901) into the request body to the member at fault ("" is the whole body).
          type: string
          pattern: '^(/([^~]|~[01])*)*$'
    Controls:
      description: Control id → value.
      type: object
      additionalProperties:
        type: number
    FeatureControls:
      description: One feature's controls; every member optional.
      type: object
      additionalProperties: false
      properties:
        measurements:
          description: |
            Measurement id → value in its unit (mm or degrees), within the measurement's
            `accepted` range; together they must also ask for a plausible shape (the control
            map's answer within the Mahalanobis distance over the feature's eigenmeshes whose
            χ² tail is that of ±4 SD for one: 422 names the measurement most at odds otherwise). Unspecified measurements are completed by their
            conditional mean given the specified ones; on an example base, from that
            example's own values, carried along by the same regression, and the feature is
            the example's own changed by as much as the control map says the change asked
            changes a face. A random feature's are drawn (random faces are shapes, their
            textures stay the base's unless attributes are given).
          $ref: '#/components/schemas/Controls'
        normalized:
          description: Measurement id → value divided by the population maximum (eq. 4). A measurement may appear in only one of `measurements` and `normalized`.
          $ref: '#/components/schemas/Controls'
        texture:
          description: Texture attribute id → value in its accepted range within (0, 1]. The region's texture is re-synthesized only when this is given. Unspecified attributes are completed by their conditional mean on the average head; on an example base they keep the example's own values, and the region is the example's own texture changed by what the texture map says the change asked changes. A skin colour given (`*_skin_dark`, `_white`, `_yellowish`, `_reddish`) also changes the skin of the rest of the head, by the colour change the examples show for it, each feature counting for its share (a quarter; of reddish skin, which the nose has not, a third); features not given a skin colour move with the head; the cap keeps its colour.
          $ref: '#/components/schemas/Controls'
        caricature:
          description: The caricature factor η on the feature's shape coefficients (§6.3). Alone, it exaggerates the base's own feature.
          type: number
          exclusiveMinimum: 0
          maximum: 4
          default: 1
    RandomControls:
      type: object
      additionalProperties: false
      required: [seed]
      properties:
        seed:
          type: integer
          minimum: 0
          maximum: 18446744073709551615
        features:
          description: The features drawn at random (default all four).
          type: array
          items:
            $ref: '#/components/schemas/FeatureId'
    FaceRequest:
      description: A base and per-feature controls.
      type: object
      additionalProperties: false
      properties:
        base:
          description: '`average` or an example id from `GET /v1/model`.'
          type: string
          default: average
        features:
          type: object
          propertyNames:
            $ref: '#/components/schemas/FeatureId'
          additionalProperties:
            $ref: '#/components/schemas/FeatureControls'
        random:
          $ref: '#/components/schemas/RandomControls'
    TextureOutput:
      description: How the texture is embedded.
      oneOf:
        - type: object
          additionalProperties: false
          required: [format]
          properties:
            format:
              const: png
        - type: object
          additionalProperties: false
          required: [format]
          properties:
            format:
              const: jpeg
            quality:
              type: integer
              minimum: 1
              maximum: 100
              default: 90
      default:
        format: png
    OutputOptions:
      type: object
      additionalProperties: false
      properties:
        level:
          description: Mesh level (2 is the paper's 36 k triangles; `GET /v1/model` lists the levels).
          type: integer
          enum: [0, 1, 2]
          default: 2
        texture:
          $ref: '#/components/schemas/TextureOutput'
    SynthesizeRequest:
      type: object
      additionalProperties: false
      properties:
        base:
          description: '`average` or an example id from `GET /v1/model`.'
          type: string
          default: average
        features:
          description: Feature id → its controls; a feature listed here is re-synthesized.
          type: object
          propertyNames:
            $ref: '#/components/schemas/FeatureId'
          additionalProperties:
            $ref: '#/components/schemas/FeatureControls'
        random:
          $ref: '#/components/schemas/RandomControls'
        output:
          $ref: '#/components/schemas/OutputOptions'
    TransferFrom:
      description: Exactly one of the two.
      type: object
      additionalProperties: false
      properties:
        example:
          type: string
        preset:
          description: A preset id of the same feature from `GET /v1/model`.
          type: string
      oneOf:
        - required: [example]
        - required: [preset]
    TransferItem:
      type: object
      additionalProperties: false
      required: [feature, from]
      properties:
        feature:
          $ref: '#/components/schemas/FeatureId'
        from:
          $ref: '#/components/schemas/TransferFrom'
        shape:
          type: boolean
          default: true
        texture:
          type: boolean
          default: true
        mode:
          type: string
          enum: [measurements, exact]
          default: measurements
    TransferRequest:
      type: object
      additionalProperties: false
      required: [features]
      properties:
        source:
          $ref: '#/components/schemas/FaceRequest'
        features:
          description: Each feature at most once.
          type: array
          items:
            $ref: '#/components/schemas/TransferItem'
        output:
          $ref: '#/components/schemas/OutputOptions'
    Range:
      type: object
      required: [min, max]
      properties:
        min:
          type: number
        max:
          type: number
    Statistics:
      description: Population statistics of a control over the model's examples.
      type: object
      required: [min, max, mean, sd, p10, p90, accepted]
      properties:
        min:
          type: number
        max:
          type: number
        mean:
          type: number
        sd:
          type: number
        p10:
          type: number
        p90:
          type: number
        accepted:
          description: The values a request may give (beyond them, 422).
          $ref: '#/components/schemas/Range'
    Measurement:
      allOf:
        - $ref: '#/components/schemas/Statistics'
        - type: object
          required: [id, label, landmarks, kind, unit, maximum]
          properties:
            id:
              type: string
              pattern: '^[a-z0-9_]+$'
            label:
              type: string
            landmarks:
              description: The landmarks it is measured between (docs/measurements.md).
              type: array
              items:
                type: string
            kind:
              type: string
              enum: [shortest, axial-x, axial-y, axial-z, tangential, inclination, angle]
            unit:
              type: string
              enum: [mm, degrees]
            mirrored:
              description: Measured on both sides and averaged.
              type: boolean
            maximum:
              description: The population maximum that `normalized` values are divided by.
              type: number
    Attribute:
      allOf:
        - $ref: '#/components/schemas/Statistics'
        - type: object
          required: [id, label]
          properties:
            id:
              type: string
              pattern: '^[a-z0-9_]+$'
            label:
              type: string
    Preset:
      description: A typical feature (a cluster of examples), for `POST /v1/transfer`.
      type: object
      required: [id, name, feature, measurements, attributes]
      properties:
        id:
          type: string
        name:
          type: string
        feature:
          $ref: '#/components/schemas/FeatureId'
        members:
          description: How many examples the cluster holds.
          type: integer
          minimum: 1
        measurements:
          $ref: '#/components/schemas/Controls'
        attributes:
          $ref: '#/components/schemas/Controls'
    Feature:
      type: object
      required: [id, measurements, attributes, presets]
      properties:
        id:
          $ref: '#/components/schemas/FeatureId'
        shape_modes:
          type: integer
        texture_modes:
          type: integer
        measurements:
          type: array
          items:
            $ref: '#/components/schemas/Measurement'
        attributes:
          type: array
          items:
            $ref: '#/components/schemas/Attribute'
        presets:
          type: array
          items:
            $ref: '#/components/schemas/Preset'
    Demographics:
      type: object
      description: >-
        Who an example is. `sex`, `age` and `ancestry` are all null for an example whose
        database recorded none (a bundle built from real scans without `subject.json`,
        docs/own-scans.md).
      required: [id, sex, age, ancestry]
      properties:
        id:
          type: string
        sex:
          type: [string, 'null']
        age:
          type: [number, 'null']
        ancestry:
          type: [string, 'null']
    Example:
      allOf:
        - $ref: '#/components/schemas/Demographics'
        - type: object
          required: [measurements, attributes]
          properties:
            measurements:
              description: All 52 measurements of the example (mm or degrees).
              $ref: '#/components/schemas/Controls'
            attributes:
              description: All 30 texture attributes of the example.
              $ref: '#/components/schemas/Controls'
    Level:
      type: object
      required: [level, vertices, triangles]
      properties:
        level:
          type: integer
          minimum: 0
        vertices:
          description: Vertices of the mesh before the texture-seam split.
          type: integer
          minimum: 1
        triangles:
          type: integer
          minimum: 1
    ModelDescription:
      type: object
      required: [bundle, format_version, generator, levels, texture, features, examples]
      properties:
        bundle:
          $ref: '#/components/schemas/BundleId'
        format_version:
          type: integer
        generator:
          description: The program that built the bundle.
          type: string
        source:
          description: What the bundle was built from.
          type: object
        units:
          const: mm
        frame:
          type: string
        accepted_sds:
          description: The accepted range of a measurement is its mean ± this many standard deviations.
          type: number
        levels:
          type: array
          minItems: 1
          items:
            $ref: '#/components/schemas/Level'
        texture:
          type: object
          required: [width, height]
          properties:
            width:
              type: integer
            height:
              type: integer
        features:
          type: array
          minItems: 4
          maxItems: 4
          items:
            $ref: '#/components/schemas/Feature'
        examples:
          type: array
          items:
            $ref: '#/components/schemas/Demographics'
    Provenance:
      description: '`asset.extras.facesynth` of every .glb.'
      type: object
      required: [bundle, generator, kind, request, resolved]
      properties:
        bundle:
          $ref: '#/components/schemas/BundleId'
        generator:
          type: string
        kind:
          type: string
          enum: [synthesize, transfer]
        request:
          description: |
            The request in its canonical form (what the ETag is computed from; requests
            for the same face in other words have the same one). Posting it again (to the route
            named by `kind`, same bundle) gives a byte-identical file: this is how to
            regenerate a face exactly.
          type: object
        resolved:
          description: |
            The values the synthesis used, per feature: all its measurements and attributes,
            whether drawn (`random`), completed or given, with `specified`
            and `specified_attributes` listing the given ones; a random feature's
            `drawn_at` is the fraction of its draw kept (1 as drawn, less when the draw
            failed the plausibility check and was pulled towards the completion of what
            was specified, to a typical shape with each measurement within the examples'
            range, or no further out than that completion). They lie within the accepted
            ranges (a completion beyond one is held to it), so posting them back as
            `measurements` is accepted, but that specifies
            all of them: the correction step, which pulls only specified measurements onto
            their targets, then pulls the drawn and completed ones too, and the face comes out
            near the original, not identical (by several mm). To regenerate a face exactly,
            post `request`.
          type: object
