// Swagger UI over this service's own OpenAPI document. No validator badge (it would call
// out), and the key entered under "Authorize" is kept for the session only.
window.ui = SwaggerUIBundle({
  url: "/openapi.json",
  dom_id: "#swagger-ui",
  validatorUrl: null,
  deepLinking: true,
  persistAuthorization: false,
  tryItOutEnabled: false,
});
