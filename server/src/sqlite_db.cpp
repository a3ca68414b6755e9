#include "ngpmpc/server/sqlite_db.h"

namespace ngpmpc::server {

void sqliteFailure(const std::string& what) { throw ServiceError(Code::kInternal, what); }

void exec(sqlite3* db, const char* sql) {
  char* error = nullptr;
  if (sqlite3_exec(db, sql, nullptr, nullptr, &error) != SQLITE_OK) {
    const std::string message = error ? error : "unknown";
    sqlite3_free(error);
    sqliteFailure(std::string("metadata: ") + message + " in: " + sql);
  }
}

}  // namespace ngpmpc::server
