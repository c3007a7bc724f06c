# A lab's CI gate, GitLab CI (.gitlab-ci.yml). `parallel: 4` runs four copies of the suite
# job, each told its index (CI_NODE_INDEX, 1-based) and count (CI_NODE_TOTAL): exactly
# osprey's --shard I/N. The image is the project's Dockerfile, pushed to your registry.
# Shards report (a failed check, exit 1, still passes the shard job), the merge judges.
variables:
  OSPREY_IMAGE: your-registry/lab/osprey:latest

stages: [suite, merge]

suite:
  stage: suite
  image:
    name: $OSPREY_IMAGE
    entrypoint: [""]
  parallel: 4
  script:
    - osprey sitl --fast --suite /opt/osprey/sitl/suites/builtin.toml --seeds 1..100
        --shard ${CI_NODE_INDEX}/${CI_NODE_TOTAL} --log-dir out/shard-${CI_NODE_INDEX}
        || test $? -eq 1
  artifacts:
    when: always
    paths: [out/]

merge:
  stage: merge
  image:
    name: $OSPREY_IMAGE
    entrypoint: [""]
  script:
    - osprey sitl merge out/shard-* --log-dir suite --junit suite/suite.xml
  artifacts:
    when: always
    paths: [suite/]
    reports:
      junit: suite/suite.xml
