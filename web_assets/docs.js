// The API docs page: Swagger UI from this server's own copy (fastapi-offline's files), started from
// this file rather than an inline script so that the page's strict CSP holds.
"use strict";
window.ui = SwaggerUIBundle({
  url: "/openapi.json",
  dom_id: "#swagger-ui",
  deepLinking: true,
  presets: [SwaggerUIBundle.presets.apis, SwaggerUIBundle.SwaggerUIStandalonePreset],
  layout: "BaseLayout",
});
