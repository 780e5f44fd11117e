# openapi-python-client settings for the CI client check.
project_name_override: hedpf-client
package_name_override: hedpf_client
post_hooks: []
content_type_overrides:
  image/*: application/octet-stream
  image/png: application/octet-stream
  application/x-tar: application/octet-stream
